"""The edge runtime: emulated arrival order, micro-batching, records and map updates."""

import numpy as np
import pytest

from adamap.config import AdaMapConfig
from adamap.edge import EdgeRuntime
from adamap.schema import DeliveredReport, MapUpdate, VehicleReport
from adamap.testing.messages import sample_report


class NoShapes:
    """A decoder stand-in that yields no clouds (the map then fuses nothing)."""

    def decode(self, columns, indices, **_):
        return [None] * len(indices)


def _delivered(report: VehicleReport, *, delay_ms: float, lost: bool = False) -> DeliveredReport:
    payload = report.encode()
    return DeliveredReport(vehicle_id=report.vehicle_id, frame=report.frame, size_bytes=len(payload),
                           delay_ms=delay_ms, delay_parts_ms={"transmission_ms": delay_ms}, sinr_db=10.0,
                           rate_bps=1e6, lost=lost, report=b"" if lost else payload)


def _reports(n, *, frame=0, objects=4):
    rng = np.random.default_rng(frame)
    reports = [sample_report(rng, objects=objects, vehicle_id=v, frame=frame) for v in range(n)]
    for r in reports:
        r.timings_ms["compute_ms"] = 10.0
    return reports


def test_records_add_up_and_follow_arrival_order():
    edge = EdgeRuntime(AdaMapConfig(), decoder=NoShapes())
    reports = _reports(3)
    delivered = [_delivered(r, delay_ms=d) for r, d in zip(reports, (50.0, 5.0, 5.0))]
    result = edge.process_frame(frame=0, stamp_ns=reports[0].stamp_ns, delivered=delivered)
    by_vehicle = {r.vehicle_id: r for r in result.records}
    assert set(by_vehicle) == {0, 1, 2}
    for record in result.records:
        assert record.total_ms == pytest.approx(record.vehicle_ms + record.transmission_ms + record.edge_queue_ms + record.edge_ms)
        assert record.edge_ms > 0
    # vehicles 1 and 2 arrive together (15 ms) and share a batch; vehicle 0 arrives at 60 ms, later
    assert by_vehicle[1].edge_ms == by_vehicle[2].edge_ms
    assert result.batches == 2
    assert by_vehicle[0].total_ms > by_vehicle[1].total_ms
    for report in reports:  # the point-cloud payload: the shapes' bytes, not the header or the boxes
        record = by_vehicle[report.vehicle_id]
        assert record.shape_bytes == sum(len(obj.shape) for obj in report.objects) > 0
        assert record.shape_bytes < record.size_bytes


def test_a_report_waits_while_the_edge_is_busy():
    edge = EdgeRuntime(AdaMapConfig(), decoder=NoShapes())
    reports = _reports(2, objects=200)
    delivered = [_delivered(reports[0], delay_ms=1.0), _delivered(reports[1], delay_ms=1.0001)]
    result = edge.process_frame(frame=0, stamp_ns=reports[0].stamp_ns, delivered=delivered)
    first, second = sorted(result.records, key=lambda r: r.transmission_ms)
    # the second arrives 0.1 us after the first batch started: it waits for that batch to end
    assert result.batches == 2
    assert first.edge_queue_ms == 0.0
    assert second.edge_queue_ms == pytest.approx(first.edge_ms - 0.0001, abs=1e-6)


def test_lost_and_malformed_reports():
    edge = EdgeRuntime(AdaMapConfig(), decoder=NoShapes())
    reports = _reports(2)
    bad = _delivered(reports[1], delay_ms=5.0)
    bad.report = b"\x93garbage"
    delivered = [_delivered(reports[0], delay_ms=5.0, lost=True), bad]
    result = edge.process_frame(frame=0, stamp_ns=reports[0].stamp_ns, delivered=delivered)
    assert [r.lost for r in result.records] == [True]
    assert edge.refusals.total == 1


def test_updates_carry_the_objects_and_a_snapshot_every_k_frames():
    config = AdaMapConfig()
    edge = EdgeRuntime(config, decoder=NoShapes())
    for frame in range(config.mapping.snapshot_every_frames + 1):
        reports = _reports(2, frame=frame)
        result = edge.process_frame(frame=frame, stamp_ns=reports[0].stamp_ns,
                                    delivered=[_delivered(r, delay_ms=5.0) for r in reports])
        kinds = [u.kind for u in result.updates]
        assert kinds == (["delta", "snapshot"] if frame % config.mapping.snapshot_every_frames == 0 else ["delta"])
        for update in result.updates:
            assert MapUpdate.decode(update.encode()).frame == frame
    assert len(edge.snapshot(frame=99, stamp_ns=1).objects) > 0
    assert {v.vehicle_id for v in edge.snapshot(frame=99, stamp_ns=1).vehicles} == {0, 1}


class RecordingDecoder(NoShapes):
    """NoShapes that notes the (RF, codec) of every shape it was asked for."""

    def __init__(self):
        self.asked = set()

    def decode(self, columns, indices, **_):
        self.asked |= {(int(columns.rf[i]), int(columns.codec[i])) for i in indices}
        return super().decode(columns, indices)


def test_warm_up_exercises_every_shape_level_and_leaves_the_map_untouched():
    decoder = RecordingDecoder()
    edge = EdgeRuntime(AdaMapConfig(), decoder=decoder)
    edge.warm_up()
    assert len(decoder.asked) == 10  # 5 RFs x 2 precisions
    assert len(edge.map) == 0 and edge.frames_done == 0 and not edge.vehicles and edge.refusals.total == 0
    result = edge.process_frame(frame=0, stamp_ns=100_000_000, delivered=[_delivered(r, delay_ms=5.0) for r in _reports(2)])
    assert {r.vehicle_id for r in result.records} == {0, 1} and edge.frames_done == 1


def test_a_malformed_presence_token_is_refused_once_while_it_lives():
    """Zenoh may report a token twice as a subscription starts (liveliness history and live): one refusal."""
    from adamap.refusals import Refusals
    from adamap.transport import Received
    from edge_agent.main import FrameBook, _presence

    class Inbox:
        def __init__(self, items):
            self.items = items

        def drain(self):
            items, self.items = self.items, []
            return items

    bad, good = "adamap/presence/vehicle/not-a-number", "adamap/presence/vehicle/3"
    book, refusals = FrameBook(), Refusals("edge")
    _presence(Inbox([Received(bad, b"", 1), Received(bad, b"", 2), Received(good, b"", 3)]), book, refusals)
    assert refusals.total == 1 and book.live == {3}
    _presence(Inbox([Received(bad, b"", 4, deleted=True), Received(bad, b"", 5)]), book, refusals)
    assert refusals.total == 2  # a token that left and came back is refused again


def test_lock_step_admission_defers_decoding_and_a_bad_copy_never_keeps_the_good_one_out():
    """In lock-step the edge keeps a delivered report's envelope and decodes its inner report with
    the frame; a second copy makes it decode the held one at once, so a bad first copy is refused
    and the good second one taken, and a good first copy keeps a second out."""
    from adamap import keys
    from adamap.transport import Received
    from edge_agent.main import FrameBook, admit

    edge, book = EdgeRuntime(AdaMapConfig(), decoder=NoShapes()), FrameBook()
    good = [_delivered(r, delay_ms=5.0) for r in _reports(3)]
    bad = _delivered(_reports(3)[1], delay_ms=5.0)
    bad.report = b"\x93garbage"

    def sample(message):
        return Received(keys.delivered_uplink(0, message.vehicle_id), message.encode(), 0)

    book.live = {0, 1, 2}
    for message in (good[0], bad, good[1], good[2], good[2]):
        item = admit(sample(message), book, edge, decode=False)
        if item is not None:
            book.add(item)
    assert edge.refusals.total == 2  # the bad copy of vehicle 1, the second copy of vehicle 2
    assert book.complete(0)
    held = book.take(0)
    undecoded = sorted(item.vehicle_id for item in held if isinstance(item, DeliveredReport))
    assert undecoded == [0, 1]  # vehicle 2's was decoded when its second copy came
    result = edge.process_frame(frame=0, stamp_ns=_reports(1)[0].stamp_ns, delivered=held)
    assert sorted(r.vehicle_id for r in result.records) == [0, 1, 2] and not any(r.lost for r in result.records)
    assert all(r.edge_ms > 0 for r in result.records) and edge.refusals.total == 2


def test_a_bad_inner_report_held_alone_is_refused_when_its_frame_is_processed():
    from adamap import keys
    from adamap.transport import Received
    from edge_agent.main import FrameBook, admit

    edge, book = EdgeRuntime(AdaMapConfig(), decoder=NoShapes()), FrameBook()
    reports = _reports(2)
    bad = _delivered(reports[1], delay_ms=5.0)
    bad.report = b"\x93garbage"
    for message in (_delivered(reports[0], delay_ms=5.0), bad):
        book.add(admit(Received(keys.delivered_uplink(0, message.vehicle_id), message.encode(), 0), book, edge, decode=False))
    assert edge.refusals.total == 0
    result = edge.process_frame(frame=0, stamp_ns=reports[0].stamp_ns, delivered=book.take(0))
    assert [r.vehicle_id for r in result.records] == [0] and edge.refusals.total == 1


def _edge_with_one_object():
    """An edge whose map holds one object, at (20, 5) m and 10 m/s along x from a CAV's report at
    1 s: (edge, that stamp, the object's id)."""
    from adamap.mapping.synthetic import descriptor_at

    edge = EdgeRuntime(AdaMapConfig(), decoder=NoShapes())
    stamp_ns = 1_000_000_000
    first = VehicleReport(vehicle_id=0, frame=0, stamp_ns=stamp_ns, ego_pose=np.zeros(6), ego_velocity_mps=np.zeros(3),
                          timings_ms={"compute_ms": 10.0}, compute_clock="thread_cpu", policy="adamap-reuse",
                          objects=[descriptor_at(20.0, 5.0, vx=10.0, stamp_ns=stamp_ns, track_id=1)])
    edge.process_frame(frame=0, stamp_ns=stamp_ns, delivered=[_delivered(first, delay_ms=5.0)])
    (object_id,) = edge.map.object_ids().tolist()
    return edge, stamp_ns, object_id


def test_a_keep_alive_refreshes_its_map_object_and_a_bad_one_is_refused_alone():
    """A keep-alive row moves its object to the CAV's measurement and marks it seen, with the
    map's own size; a row of an object the map no longer holds does nothing; malformed rows are
    refused while the report's descriptors still count."""
    from adamap.mapping.synthetic import descriptor_at
    from adamap.schema import pack_keep_alives

    edge, stamp_ns, object_id = _edge_with_one_object()
    size = edge.map.table.size_m[0].copy()
    later = stamp_ns + 300_000_000
    covariance = np.diag([0.01, 0.01, 0.04, 0.04])
    refresh = VehicleReport(vehicle_id=0, frame=3, stamp_ns=later, ego_pose=np.zeros(6), ego_velocity_mps=np.zeros(3),
                            timings_ms={"compute_ms": 10.0}, compute_clock="thread_cpu", policy="adamap-reuse", objects=[],
                            keep_alive=pack_keep_alives([object_id, object_id + 99], [[23.2, 5.1], [0.0, 0.0]], [0.0, 0.0],
                                                        [[10.0, 0.0], [0.0, 0.0]], [covariance, covariance], origin_m=np.zeros(2)))
    result = edge.process_frame(frame=3, stamp_ns=later, delivered=[_delivered(refresh, delay_ms=5.0)])
    table = edge.map.table
    assert edge.map.object_ids().tolist() == [object_id]  # matched, not a new object; the unknown id did nothing
    assert table.last_seen_ns[0] == later and abs(table.x[0, 0] - 23.2) < 0.15 and np.allclose(table.size_m[0], size)
    assert result.records[0].objects_sent == 2 and edge.refusals.total == 0
    refresh.frame, refresh.stamp_ns = 4, later + 100_000_000
    refresh.keep_alive = refresh.keep_alive[:-1]
    refresh.objects = [descriptor_at(24.2, 5.0, vx=10.0, stamp_ns=refresh.stamp_ns, track_id=1)]
    result = edge.process_frame(frame=4, stamp_ns=refresh.stamp_ns, delivered=[_delivered(refresh, delay_ms=5.0)])
    assert edge.refusals.total == 1 and result.records[0].objects_sent == 1 and table.last_seen_ns[0] == refresh.stamp_ns


def test_a_seen_id_keeps_its_object_confirmed_where_the_map_predicts_it_and_a_bad_list_is_refused_alone():
    """An id in a report's `seen` list marks its object seen at the report's stamp, predicted
    there without a measurement (on its track, its covariance grown as an unseen one's); an id
    the map no longer holds does nothing; a malformed list is refused, the report still counts."""
    from adamap.mapping import kalman
    from adamap.schema import pack_seen

    edge, stamp_ns, object_id = _edge_with_one_object()
    table = edge.map.table
    state = table.x[0].copy()
    _, predicted = kalman.predict(table.x[:1], table.P[:1], np.array([0.3]), accel_std_mps2=AdaMapConfig().mapping.process_noise_mps2)
    later = stamp_ns + 300_000_000
    seen = VehicleReport(vehicle_id=0, frame=3, stamp_ns=later, ego_pose=None, ego_velocity_mps=None,
                         timings_ms={"compute_ms": 10.0}, compute_clock="thread_cpu", policy="adamap-reuse", objects=[],
                         seen=pack_seen([object_id + 99, object_id]))
    result = edge.process_frame(frame=3, stamp_ns=later, delivered=[_delivered(seen, delay_ms=5.0)])
    assert edge.map.object_ids().tolist() == [object_id] and table.last_seen_ns[0] == later
    np.testing.assert_allclose(table.x[0], [state[0] + 0.3 * state[2], state[1] + 0.3 * state[3], state[2], state[3]], atol=1e-9)
    np.testing.assert_allclose(table.P[0], predicted[0])  # no measurement: the next row weighs in fully
    assert table.updated_ns[0] == later and table.viewers[0] == [0]
    assert result.records[0].objects_sent == 2 and edge.refusals.total == 0
    seen.frame, seen.stamp_ns, seen.seen = 4, later + 100_000_000, [object_id, 0]  # a difference of 0: a repeated id
    result = edge.process_frame(frame=4, stamp_ns=seen.stamp_ns, delivered=[_delivered(seen, delay_ms=5.0)])
    assert edge.refusals.total == 1 and result.records[0].objects_sent == 0 and table.last_seen_ns[0] == later


def test_a_keep_alive_row_with_a_shape_fuses_it_into_its_object_and_counts_it():
    """A shape in `row_shapes` reaches the decoder with its row (codec, RF, bytes) and fuses into
    the row's map object; the record counts it as a latent and its bytes as shape bytes."""
    from adamap.schema import pack_keep_alives, pack_row_shapes

    class Seen(NoShapes):
        def __init__(self):
            self.asked = []

        def decode(self, columns, indices, **_):
            self.asked += [(int(columns.codec[i]), int(columns.rf[i]), columns.shapes[i]) for i in indices]
            return [np.random.default_rng(0).uniform(-1, 1, (64, 3)) for _ in indices]

    edge, stamp_ns, object_id = _edge_with_one_object()
    edge.decoder = decoder = Seen()
    later = stamp_ns + 300_000_000
    covariance = np.diag([0.01, 0.01, 0.04, 0.04])
    report = VehicleReport(vehicle_id=0, frame=3, stamp_ns=later, ego_pose=np.zeros(6), ego_velocity_mps=np.zeros(3),
                           timings_ms={"compute_ms": 10.0}, compute_clock="thread_cpu", policy="adamap-reuse", objects=[],
                           keep_alive=pack_keep_alives([object_id + 99, object_id], [[0.0, 0.0], [23.0, 5.0]], [0.0, 0.0],
                                                       [[0.0, 0.0], [10.0, 0.0]], [covariance, covariance], origin_m=np.zeros(2)),
                           row_shapes=pack_row_shapes([1], ["vae-int8"], [64], [120], [b"z" * 18]))
    result = edge.process_frame(frame=3, stamp_ns=later, delivered=[_delivered(report, delay_ms=5.0)])
    assert decoder.asked == [(2, 64, b"z" * 18)] and edge.map.table.shape_stamp_ns[0] == later
    record = result.records[0]
    assert record.objects_with_latent == 1 and record.rf_counts == {"64": 1} and record.shape_bytes == 18
    report.frame, report.stamp_ns, report.row_shapes = 4, later + 100_000_000, [[5, 2, 64, 120, b"z" * 18]]  # no row 5
    result = edge.process_frame(frame=4, stamp_ns=report.stamp_ns, delivered=[_delivered(report, delay_ms=5.0)])
    assert edge.refusals.total == 1 and result.records[0].objects_sent == 2 and result.records[0].shape_bytes == 0


def test_object_table_resolves_a_rows_low_id_bits_to_the_nearest_object_with_them():
    from adamap.mapping.table import ObjectTable

    table = ObjectTable()
    table.append(4)
    table.object_id[:] = [7, 2**16 + 7, 9, 2**17 + 3]
    table.x[:, :2] = [[0.0, 0.0], [100.0, 0.0], [5.0, 5.0], [50.0, 50.0]]
    rows = table.resolve([7, 7, 9, 3, 4], [[99.0, 1.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]], modulus=2**16)
    assert rows.tolist() == [1, 0, 2, 3, -1]
    assert ObjectTable().resolve([1], [[0.0, 0.0]], modulus=2**16).tolist() == [-1]


def test_object_table_finds_rows_by_id_in_any_order():
    from adamap.mapping.table import ObjectTable

    table = ObjectTable()
    assert table.rows_of([3]).tolist() == [-1]
    table.append(4)
    table.object_id[:] = [7, 2, 9, 5]
    assert table.rows_of([9, 4, 7, 5, 100]).tolist() == [2, -1, 0, 3, -1]
    assert table.row_of(2) == 1
    with pytest.raises(KeyError):
        table.row_of(4)


def test_a_report_without_its_pose_places_its_vehicle_where_its_last_pose_dead_reckons_it():
    edge = EdgeRuntime(AdaMapConfig(), decoder=NoShapes())
    first, second = _reports(2, frame=0)[0], _reports(1, frame=1)[0]
    first.ego_pose, first.ego_velocity_mps = np.array([50.0, -20.0, 2.5, 0.0, 0.0, 1.0]), np.array([-8.0, 6.0, 0.0])
    second.ego_pose = second.ego_velocity_mps = None
    second.stamp_ns = first.stamp_ns + 100_000_000
    orphan = _reports(2, frame=1)[1]  # vehicle 1 never sent its pose
    orphan.ego_pose = orphan.ego_velocity_mps = None
    edge.process_frame(frame=0, stamp_ns=first.stamp_ns, delivered=[_delivered(first, delay_ms=5.0)])
    result = edge.process_frame(frame=1, stamp_ns=second.stamp_ns,
                                delivered=[_delivered(second, delay_ms=5.0), _delivered(orphan, delay_ms=5.0)])
    assert sorted(r.vehicle_id for r in result.records) == [0, 1] and edge.refusals.total == 1  # counted, its boxes kept
    np.testing.assert_allclose(edge.vehicles[0].pose, [49.2, -19.4, 2.5, 0.0, 0.0, 1.0], atol=1e-5)
    assert result.records[[r.vehicle_id for r in result.records].index(1)].objects_sent == len(orphan.objects)
