"""Wire schema: round trips, strict validation, fuzzing and size accounting."""

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adamap import schema
from adamap.schema import (
    DECODERS,
    DeliveredReport,
    EgoStates,
    FrameDone,
    MapObject,
    MapUpdate,
    SCHEMA_VERSION,
    SchemaError,
    Tick,
    VehicleReport,
    pack_fields,
    reckon_ego,
    wire_fields,
)
from adamap.testing.messages import sample_descriptor, sample_report, sample_update

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False, width=32)


def vec(n, lo=-1e3, hi=1e3):
    return st.lists(st.floats(lo, hi, allow_nan=False, width=32), min_size=n, max_size=n).map(np.array)


@st.composite
def descriptors(draw, stamp_ns):
    rf = draw(st.sampled_from([0, 4, 8, 16, 32, 64]))
    codec = "none" if rf == 0 else draw(st.sampled_from(["vae-float16", "vae-int8"]))
    return schema.ObjectDescriptor(
        track_id=draw(st.integers(0, 2**40)),
        center_m=draw(vec(3, -1e4, 1e4)),
        yaw_rad=draw(st.floats(-3.0, 3.0, width=32)),
        size_m=draw(vec(3, 0.0, 20.0)),
        label=draw(st.sampled_from(schema.LABELS)),
        label_probability=draw(st.floats(0, 1, width=32)),
        existence_probability=draw(st.floats(0, 1, width=32)),
        velocity_mps=draw(vec(3, -50, 50)),
        kalman_covariance=np.diag(draw(vec(4, 0.0, 100.0))),
        shape_codec=codec,
        rf=rf,
        shape=draw(st.binary(max_size=512)),
        num_points=draw(st.integers(0, 100_000)),
        stamp_ns=stamp_ns - draw(st.integers(0, 10**9)),
    )


@st.composite
def reports(draw):
    stamp_ns = draw(st.integers(10**9, 2**62))
    return VehicleReport(
        vehicle_id=draw(st.integers(0, 2**31 - 1)),
        frame=draw(st.integers(0, 2**31)),
        stamp_ns=stamp_ns,
        ego_pose=draw(vec(6)),
        ego_velocity_mps=draw(vec(3, -50, 50)),
        timings_ms=draw(st.dictionaries(st.text("abcdefgh_", min_size=1, max_size=12), st.floats(0, 1e4), max_size=6)),
        compute_clock=draw(st.sampled_from(schema.COMPUTE_CLOCKS)),
        policy=draw(st.sampled_from(["adamap", "vips", "adamap-lite"])),
        objects=draw(st.lists(descriptors(stamp_ns), max_size=8)),
        cell_id=draw(st.integers(0, 65535)),
    )


def assert_descriptor_close(a, b):
    np.testing.assert_allclose(b.center_m, a.center_m, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(b.size_m, a.size_m, rtol=2e-3, atol=1e-3)
    np.testing.assert_allclose(b.velocity_mps, a.velocity_mps, rtol=2e-3, atol=1e-3)
    np.testing.assert_allclose(b.kalman_covariance, a.kalman_covariance, rtol=2e-3, atol=1e-3)
    assert abs(b.yaw_rad - a.yaw_rad) < 2e-3
    assert abs(b.label_probability - a.label_probability) < 1e-3
    assert abs(b.existence_probability - a.existence_probability) < 1e-3
    assert (b.track_id, b.label, b.shape_codec, b.rf, b.shape, b.num_points, b.stamp_ns) == (
        a.track_id, a.label, a.shape_codec, a.rf, a.shape, a.num_points, a.stamp_ns)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(reports())
def test_vehicle_report_round_trip(report):
    decoded = VehicleReport.decode(report.encode())
    assert (decoded.vehicle_id, decoded.frame, decoded.stamp_ns, decoded.policy) == (
        report.vehicle_id, report.frame, report.stamp_ns, report.policy)
    np.testing.assert_allclose(decoded.ego_pose, report.ego_pose.astype(np.float64))
    assert decoded.timings_ms == pytest.approx(report.timings_ms)
    assert len(decoded.objects) == len(report.objects)
    for sent, got in zip(report.objects, decoded.objects):
        assert_descriptor_close(sent, got)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 30), st.sampled_from(["delta", "snapshot"]), st.integers(0, 2**32))
def test_map_update_round_trip(n, kind, seed):
    update = sample_update(np.random.default_rng(seed), objects=n, kind=kind)
    decoded = MapUpdate.decode(update.encode())
    assert decoded.kind == kind and decoded.removed == update.removed
    for sent, got in zip(update.objects, decoded.objects):
        assert sent.changed_fields().keys() == got.changed_fields().keys()
        np.testing.assert_array_equal(got.shape_points, sent.shape_points)
        np.testing.assert_array_equal(got.center_m, sent.center_m)


def test_delta_carries_only_changed_fields():
    delta = MapUpdate(frame=3, stamp_ns=1, kind="delta", cell_id=0,
                      objects=[MapObject(object_id=7, yaw_rad=0.25)], removed=[], vehicles=[])
    wire = msgpack.unpackb(delta.encode())
    assert wire["objects"] == [{"object_id": 7, "yaw_rad": 0.25}]
    assert MapUpdate.decode(delta.encode()).objects[0].changed_fields() == {"yaw_rad": 0.25}


def test_small_messages_round_trip():
    tick = Tick(frame=5, stamp_ns=500_000_000, run_id="run-1")
    assert Tick.decode(tick.encode()) == tick
    done = FrameDone(agent="vehicles-0", frame=5, vehicle_ids=[1, 2, 3])
    assert FrameDone.decode(done.encode()) == done
    inner = sample_report(np.random.default_rng(1)).encode()
    delivered = DeliveredReport(vehicle_id=0, frame=0, size_bytes=len(inner), delay_ms=12.5,
                                delay_parts_ms={"transmission_ms": 10.0, "access_ms": 2.5},
                                sinr_db=10.0, rate_bps=1e6, lost=False, report=inner)
    back = DeliveredReport.decode(delivered.encode())
    assert back.report == inner and back.delay_parts_ms == delivered.delay_parts_ms


def test_a_report_may_leave_its_ego_state_to_dead_reckoning():
    report = sample_report(np.random.default_rng(5), objects=2)
    full = len(report.encode())
    report.ego_pose = report.ego_velocity_mps = None
    payload = report.encode()
    assert full - len(payload) == 38  # two nils for 24 + 12 raw bytes and their headers
    for decoded in (VehicleReport.decode(payload), VehicleReport.decode_header(payload), VehicleReport.decode_columns(payload)[0]):
        assert decoded.reckoned and decoded.ego_pose is None and decoded.ego_velocity_mps is None
    assert len(VehicleReport.decode(payload).objects) == 2


def test_ego_states_dead_reckon_from_the_last_pose_a_vehicle_sent():
    egos = EgoStates(max_age_s=2.0)
    with pytest.raises(SchemaError, match="no earlier pose"):
        egos.resolve(7, 0, None, None)
    pose, velocity = egos.resolve(7, 1_000_000_000, [10.0, 20.0, 2.0, 0.01, 0.02, 1.5], [4.0, -2.0, 0.5])
    assert pose == (10.0, 20.0, 2.0, 0.01, 0.02, 1.5) and velocity == (4.0, -2.0, 0.5)
    pose, velocity = egos.resolve(7, 1_500_000_000, None, None)
    assert pose == pytest.approx((12.0, 19.0, 2.25, 0.01, 0.02, 1.5)) and velocity == (4.0, -2.0, 0.5)
    assert reckon_ego([10.0, 20.0, 2.0, 0.01, 0.02, 1.5], [4.0, -2.0, 0.5], 0.5) == pytest.approx(pose)
    egos.resolve(7, 1_800_000_000, [0.0, 0.0, 2.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert egos.resolve(7, 1_700_000_000, None, None)[0] == pytest.approx(reckon_ego(
        [10.0, 20.0, 2.0, 0.01, 0.02, 1.5], [4.0, -2.0, 0.5], 0.7))  # decoded late: from the pose before it, not the newer one
    assert egos.resolve(7, 1_900_000_000, None, None)[0] == pytest.approx((0.1, 0.0, 2.0, 0.0, 0.0, 0.0))
    with pytest.raises(SchemaError, match="no earlier pose"):
        egos.resolve(7, 900_000_000, None, None)
    with pytest.raises(SchemaError, match="at most 2 s"):
        egos.resolve(7, 4_000_000_000, None, None)
    with pytest.raises(SchemaError):
        egos.resolve(8, 1_500_000_000, None, None)  # references are per vehicle
    egos.resolve(9, 0, [9.99e4, 0.0, 0.0, 0.0, 0.0, 0.0], [199.0, 0.0, 0.0])
    with pytest.raises(SchemaError, match="leaves"):
        egos.resolve(9, 1_000_000_000, None, None)  # never a pose out of the schema's bounds into the map


def _payload(**changes):
    report = sample_report(np.random.default_rng(2), objects=2)
    wire = wire_fields(VehicleReport, report.encode())
    wire.update(changes)
    return pack_fields(VehicleReport, wire)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"v": 99}, "schema version 99"),
        ({"type": 3}, "expected 'VehicleReport'"),
        ({"frame": -1}, "VehicleReport.frame"),
        ({"frame": 1.5}, "expected an integer"),
        ({"vehicle_id": "7"}, "expected a number"),
        ({"compute_clock": "sundial"}, "not one of"),
        ({"timings_ms": [0, float("nan")]}, "not finite"),
        ({"timings_ms": ["compute_ms", 1.0, 0, 2.0]}, "appears twice"),
        ({"timings_ms": [99, 1.0]}, "code 99 is not one of"),
        ({"timings_ms": {"compute_ms": 1.0}}, "flat list"),
        ({"timings_ms": [0]}, "flat list"),
        ({"compute_clock": 2}, "code 2 is not one of"),
        ({"policy": True}, "expected a string"),
        ({"ego_pose": b"\x00" * 23}, "expected 24 bytes"),
        ({"ego_pose": b"\x00" * 28}, "expected 24 bytes"),
        ({"ego_pose": {"dtype": "float32", "shape": [6], "data": b"\x00" * 24}}, "expected 24 bytes"),
        ({"ego_pose": np.full(6, np.inf, "<f4").tobytes()}, "NaN or infinity"),
        ({"ego_velocity_mps": np.array([0, 300, 0], "<f4").tobytes()}, "out of range"),
        ({"cell_id": None}, "missing field 'cell_id'"),
        ({"objects": [[1, 2, 3]]}, "9-item descriptor"),
        ({"objects": [None] * 5000}, "at most 1024"),
        ({"extra": 1, "area_points": b"", "keep_alive": b"", "seen": [3], "row_shapes": []}, "17 values, expected 2 to 16"),
        ({"keep_alive": "rows"}, "keep_alive"),
        ({"ego_velocity_mps": None}, "travel together"),
        ({"ego_pose": None}, "travel together"),
    ],
)
def test_invalid_reports_are_refused_with_a_reason(changes, message):
    with pytest.raises(SchemaError, match=message):
        VehicleReport.decode(_payload(**changes))


def test_descriptor_with_nan_or_bad_size_is_refused():
    wire = wire_fields(VehicleReport, sample_report(np.random.default_rng(3), objects=1).encode())
    bad = list(wire["objects"][0])
    small = np.frombuffer(bad[2], "<f2").copy()
    small[1] = np.nan
    bad[2] = small.tobytes()
    wire["objects"] = [bad]
    with pytest.raises(SchemaError, match=r"objects\[0\].attributes: holds NaN"):
        VehicleReport.decode(pack_fields(VehicleReport, wire))
    small[1] = -3.0
    bad[2] = small.tobytes()
    with pytest.raises(SchemaError, match="box size out of range"):
        VehicleReport.decode(pack_fields(VehicleReport, wire))


def _mutations(rng, valid: list[bytes], count: int):
    for i in range(count):
        base = bytearray(valid[i % len(valid)])
        kind = i % 5
        if kind == 0:
            yield bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8))
        elif kind == 1 and base:
            for _ in range(int(rng.integers(1, 8))):
                base[int(rng.integers(0, len(base)))] = int(rng.integers(0, 256))
            yield bytes(base)
        elif kind == 2:
            yield bytes(base[: int(rng.integers(0, len(base) + 1))])
        elif kind == 3:
            cut = int(rng.integers(0, len(base) + 1))
            yield bytes(base[:cut] + rng.integers(0, 256, 16, dtype=np.uint8).tobytes() + base[cut:])
        else:
            yield pack_fields(VehicleReport, {"v": SCHEMA_VERSION, "type": "VehicleReport", "objects": [[0] * 9] * int(rng.integers(0, 3)),
                                              "frame": float("inf"), "stamp_ns": 2**64 - 1})


def test_fuzz_every_decoder_raises_only_schema_error():
    rng = np.random.default_rng(4)
    valid = [sample_report(rng, objects=3).encode(), sample_update(rng).encode(),
             Tick(frame=1, stamp_ns=1, run_id="r").encode(), FrameDone(agent="a", frame=1).encode()]
    accepted = 0
    for payload in _mutations(rng, valid, 12_000):
        for decoder in DECODERS.values():
            try:
                decoder.decode(payload)
                accepted += 1
            except SchemaError:
                pass
    # Some single-byte mutations still spell a valid message (e.g. a changed number); most do not.
    assert accepted < 12_000 * 0.2


def test_decoders_refuse_oversized_and_non_bytes():
    with pytest.raises(SchemaError, match="more than"):
        VehicleReport.decode(b"\x00" * (schema.MAX_MESSAGE_BYTES + 1))
    with pytest.raises(SchemaError, match="payload must be bytes"):
        VehicleReport.decode("text")


def test_encoded_size_is_what_travels_and_grows_with_latents():
    rng = np.random.default_rng(5)
    empty = sample_report(rng, objects=0)
    base = len(empty.encode())
    for rf, latent_bytes in [(64, 32), (4, 512)]:
        empty.objects = [sample_descriptor(rng, rf=rf, stamp_ns=empty.stamp_ns)]
        one = len(empty.encode()) - base
        assert latent_bytes < one <= latent_bytes + 70
    empty.objects = [sample_descriptor(rng, rf=64, stamp_ns=empty.stamp_ns) for _ in range(10)]
    ten = len(empty.encode()) - base
    assert ten <= 10 * 100  # an RF 64 float16 object with all its fields: at most 100 bytes


def test_header_decode_validates_the_envelope_and_skips_descriptors():
    report = sample_report(np.random.default_rng(7), objects=5, vehicle_id=3)
    header = VehicleReport.decode_header(report.encode())
    assert (header.vehicle_id, header.frame, header.objects) == (3, report.frame, [])
    with pytest.raises(SchemaError, match="descriptor arrays"):
        VehicleReport.decode_header(_payload(objects=[[1, 2]]))
    with pytest.raises(SchemaError, match="VehicleReport.frame"):
        VehicleReport.decode_header(_payload(frame=-1))


def test_the_control_planes_byte_estimates_match_the_wire():
    """HEADER_BYTES and DESCRIPTOR_BYTES are what the optimiser budgets airtime with."""
    from adamap.control.latency import DESCRIPTOR_BYTES, HEADER_BYTES
    from adamap.vehicle import REPORTED_TIMINGS

    report = sample_report(np.random.default_rng(5), objects=0, vehicle_id=123, frame=57)
    report.timings_ms = {name: value for name, value in zip(REPORTED_TIMINGS, (15.0,))}  # whole milliseconds
    sizes = {}
    for policy in ("adamap", "adamap-reuse", "no-represent"):
        report.policy = policy
        sizes[policy] = len(report.encode())
    assert all(abs(size - HEADER_BYTES) <= 10 for size in sizes.values()), sizes
    box_only = sample_descriptor(np.random.default_rng(6))
    box_only.shape_codec, box_only.rf, box_only.shape = "none", 0, b""
    report.objects = [box_only] * 4
    per_descriptor = (len(report.encode()) - sizes["no-represent"]) / 4
    assert abs(per_descriptor - DESCRIPTOR_BYTES) <= 8, per_descriptor


def test_seen_lists_round_trip_as_differences_and_bad_ones_are_refused():
    from adamap.schema import MAX_SEEN_ID, pack_seen, unpack_seen

    assert pack_seen([]) is None and pack_seen([1500, 1402, 9]) == [9, 1393, 98]
    report = sample_report(np.random.default_rng(0), objects=0)
    report.seen = pack_seen([1500, 1402, 9, MAX_SEEN_ID])
    decoded = VehicleReport.decode(report.encode())
    assert unpack_seen(decoded.seen).tolist() == [9, 1402, 1500, MAX_SEEN_ID]
    assert len(report.encode()) - len(VehicleReport.decode(sample_report(np.random.default_rng(0), objects=0).encode()).encode()) < 16
    for bad in ([5, 3, 0], [5, -1]):
        with pytest.raises(SchemaError, match="positive difference"):
            unpack_seen(bad)
    with pytest.raises(SchemaError, match="beyond"):
        unpack_seen([MAX_SEEN_ID, 1])
    with pytest.raises(ValueError):
        pack_seen([3, 3])
    with pytest.raises(SchemaError, match="seen"):
        VehicleReport.decode(_payload(seen=[1.5]))


def test_row_shapes_round_trip_and_bad_ones_are_refused():
    from adamap.schema import pack_row_shapes, unpack_row_shapes

    assert pack_row_shapes([], [], [], [], []) is None
    report = sample_report(np.random.default_rng(0), objects=0)
    report.row_shapes = pack_row_shapes([2, 0], ["vae-int8", "vae-float16"], [64, 4], [180, 35], [b"a" * 18, b"b" * 512])
    indices, codecs, rfs, points, shapes = unpack_row_shapes(VehicleReport.decode(report.encode()).row_shapes, rows=3)
    assert indices.tolist() == [2, 0] and codecs.tolist() == [2, 1] and rfs.tolist() == [64, 4] and points.tolist() == [180, 35]
    assert shapes == [b"a" * 18, b"b" * 512]
    bad = [([[3, 2, 64, 1, b""]], "row index"), ([[0, 9, 64, 1, b""]], "codec"), ([[0, 2, 2048, 1, b""]], "rf"),
           ([[0, 2, 64, 1, "text"]], "shape"), ([[0, 2, 64, 1, b""], [0, 2, 64, 1, b""]], "two shapes"), ([[0, 2]], "5-item")]
    for value, message in bad:
        with pytest.raises(SchemaError, match=message):
            unpack_row_shapes(value, rows=3)
    with pytest.raises(SchemaError, match="row_shapes"):
        VehicleReport.decode(_payload(row_shapes=[[1, 2, 3]]))


def test_keep_alive_rows_round_trip_and_bad_ones_are_refused():
    from adamap.schema import KEEP_ALIVE_BYTES, pack_keep_alives, unpack_keep_alives

    covariance = np.diag([0.04, 0.09, 0.25, 0.25])
    origin = np.array([1e4 - 40.0, 12.0, 2.5])  # the ego position: centres travel as centimetre offsets from it
    payload = pack_keep_alives([7, 2**20 + 5], [[1e4 + 10.5, -3.25, 0.8], [1e4, 2.0, 0.7]], [0.5, -3.0], [[4.0, -1.0, 0.0], [0.0, 0.0, 0.0]],
                               [covariance, covariance], origin_m=origin)
    assert len(payload) == 2 * KEEP_ALIVE_BYTES == 28
    report = sample_report(np.random.default_rng(0), objects=0)
    report.keep_alive = payload
    rows = unpack_keep_alives(VehicleReport.decode(report.encode()).keep_alive, origin_m=origin)
    assert rows["object_id"].tolist() == [7, 5]  # the ids modulo ROW_ID_MODULUS
    assert np.allclose(rows["center_m"], [[1e4 + 10.5, -3.25], [1e4, 2.0]], atol=0.005)
    assert np.allclose(rows["velocity_mps"], [[4, -1], [0, 0]], atol=1e-3) and np.allclose(rows["yaw_rad"], [0.5, -3.0], atol=2e-3)
    assert np.allclose(rows["position_std_m"], np.sqrt(0.065), atol=0.01) and np.allclose(rows["velocity_std_mps"], 0.5, atol=0.02)
    tiny = unpack_keep_alives(pack_keep_alives([1], [[0.0, 0.0]], [0.0], [[0.0, 0.0]], [np.zeros((4, 4))], origin_m=[0, 0]),
                              origin_m=[0, 0])
    assert tiny["position_std_m"][0] > 0 and tiny["velocity_std_mps"][0] > 0  # never certain: at least a step
    for far in ([[400.0, 0.0]], [[np.nan, 0.0]]):
        with pytest.raises(ValueError, match="327 m"):
            pack_keep_alives([1], far, [0.0], [[0.0, 0.0]], [covariance], origin_m=[0, 0])
    with pytest.raises(SchemaError, match="rows of 14"):
        unpack_keep_alives(payload[:-1], origin_m=origin)
    nan = pack_keep_alives([1], [[0.0, 0.0]], [np.nan], [[0.0, 0.0]], [covariance], origin_m=[0, 0])
    with pytest.raises(SchemaError, match=r"keep_alive\[0\].yaw_rad"):
        unpack_keep_alives(nan, origin_m=[0, 0])
    fast = pack_keep_alives([1], [[0.0, 0.0]], [0.0], [[500.0, 0.0]], [covariance], origin_m=[0, 0])
    with pytest.raises(SchemaError, match="speed out of range"):
        unpack_keep_alives(fast, origin_m=[0, 0])
    with pytest.raises(SchemaError, match="centre out of range"):
        unpack_keep_alives(payload, origin_m=[1e5, 0.0])  # an origin at the bound, the centre beyond it
    zero = bytearray(payload[:KEEP_ALIVE_BYTES])
    zero[-2] = 0  # a position deviation of no steps
    with pytest.raises(SchemaError, match=r"position_std: zero"):
        unpack_keep_alives(bytes(zero), origin_m=origin)
