"""The channel-emulator process logic: routing, refusals, lock-step and real-time forwarding."""

import importlib.util
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from adamap import keys
from adamap.channel.model import ChannelModel
from adamap.config import ChannelConfig
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport, SchemaError, Tick, VehicleReport, pack_fields, wire_fields
from adamap.testing import MemoryBus
from adamap.testing.messages import sample_report
from launch.emulator_overhead import measure_overhead
from channel_emulator.main import Emulator, RealTime, run, stopped
from channel_emulator.routing import routing_fields


def _emulator(tmp_path=None, **changes):
    return Emulator(ChannelModel(ChannelConfig(**changes)), Refusals("emulator", tmp_path))


def test_route_carries_the_same_bytes_and_the_delay():
    emulator = _emulator()
    report = sample_report(np.random.default_rng(0), objects=5, vehicle_id=3, frame=2)
    payload = report.encode()
    deliver_at_s, key, message = emulator.route(keys.vehicle_descriptors(3), payload)
    delivered = DeliveredReport.decode(message)
    assert key == keys.delivered_uplink(0, 3)
    assert delivered.report == payload and delivered.size_bytes == len(payload)
    assert delivered.delay_ms > 0
    assert abs(sum(delivered.delay_parts_ms.values()) - delivered.delay_ms) < 1e-6
    sent_s = report.stamp_ns * 1e-9 + report.timings_ms["compute_ms"] * 1e-3
    assert abs((deliver_at_s - sent_s) * 1e3 - delivered.delay_ms) < 1e-6


def test_bigger_reports_take_longer():
    delays = []
    for objects in (1, 60):  # the same vehicle at the same pose and time; only the size differs
        report = sample_report(np.random.default_rng(1), objects=1, vehicle_id=4)
        report.objects = report.objects * objects
        emulator = _emulator()
        delays.append(DeliveredReport.decode(emulator.route(keys.vehicle_descriptors(4), report.encode())[2]).delay_ms)
    assert delays[1] > delays[0]


def test_bad_and_spoofed_reports_are_refused_and_counted(tmp_path):
    emulator = _emulator(tmp_path)
    assert emulator.route(keys.vehicle_descriptors(1), b"\x93garbage") is None
    payload = sample_report(np.random.default_rng(2), vehicle_id=1).encode()
    assert emulator.route(keys.vehicle_descriptors(2), payload) is None
    assert emulator.refusals.total == 2
    emulator.refusals.close()
    assert len((tmp_path / "refused.jsonl").read_text().splitlines()) == 2


def test_forced_losses_are_forwarded_as_lost():
    emulator = _emulator(loss_rate=1.0)
    payload = sample_report(np.random.default_rng(3), vehicle_id=6).encode()
    message = DeliveredReport.decode(emulator.route(keys.vehicle_descriptors(6), payload)[2])
    assert message.lost and message.report == b""
    assert emulator.lost == 1


def _serve(bus, emulator, clock):
    thread = threading.Thread(target=run, args=(bus, emulator), kwargs={"clock": clock, "poll_s": 0.01}, daemon=True)
    thread.start()
    time.sleep(0.05)
    return thread


def test_lockstep_forwards_at_once_and_realtime_holds():
    rng = np.random.default_rng(4)
    payload = sample_report(rng, objects=20, vehicle_id=7).encode()
    for clock in ("lockstep", "realtime"):
        with MemoryBus() as bus:
            out = bus.subscribe(keys.cell_delivered_uplink(0))
            thread = _serve(bus, _emulator(), clock)
            sent = time.monotonic_ns()
            bus.put(keys.vehicle_descriptors(7), payload)
            got = out.get(timeout_s=5)
            held_ms = (got.received_ns - sent) / 1e6
            delay_ms = DeliveredReport.decode(got.payload).delay_ms
            bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
            thread.join(5)
            assert not thread.is_alive()
            if clock == "realtime":
                assert held_ms >= delay_ms * 0.9
            else:
                assert held_ms < delay_ms  # forwarded at once: the delay only travels with it


def test_a_batch_is_routed_like_reports_one_by_one():
    rng = np.random.default_rng(5)
    items = [(keys.vehicle_descriptors(v), sample_report(rng, objects=3, vehicle_id=v, frame=f).encode(), 0.1 * f + 0.001 * v)
             for f in range(2) for v in (4, 9, 2)]
    items.append((keys.vehicle_descriptors(9), items[1][1], 0.15))  # vehicle 9 twice in the batch: it queues
    items.insert(2, (keys.vehicle_descriptors(3), b"not msgpack", 0.0))
    batched, single = _emulator(), _emulator()
    together = batched.admit_batch(items)
    alone = [single.admit(key, payload, sent_s=sent_s) for key, payload, sent_s in items]
    assert together[2] is None and alone[2] is None and batched.refusals.total == 1
    assert [r and (r.key, r.delivery) for r in together] == [r and (r.key, r.delivery) for r in alone]
    assert [batched.finish(r) for r in together if r] == [single.finish(r) for r in alone if r]


def _fault_corpus():
    """The fleet fault tests' malformed reports (tests/fault/corpus.py)."""
    spec = importlib.util.spec_from_file_location("fault_corpus", Path(__file__).parent / "fault" / "corpus.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.vehicle_report_corpus(3, 2, oversize=True)


def _header_cases() -> list[tuple[bytes, str]]:
    """Reports altered one header field at a time (and the fault corpus's), each with why."""
    rng = np.random.default_rng(6)
    wire = wire_fields(VehicleReport, sample_report(rng, objects=2, vehicle_id=3).encode())

    def vector(values, dtype="<f4"):
        return np.asarray(values, dtype).tobytes()

    changes = {
        "pose as an array map": {"ego_pose": {"dtype": "float32", "shape": [6], "data": wire["ego_pose"]}},
        "velocity short": {"ego_velocity_mps": wire["ego_velocity_mps"][:8]},
        "pose float16": {"ego_pose": vector([1, 2, 3, 0, 0, 0], "<f2")},
        "pose float64": {"ego_pose": vector([1, 2, 3, 0, 0, 0], "<f8")},
        "velocity out of range": {"ego_velocity_mps": vector([0, 300.0, 0])},
        "velocity NaN": {"ego_velocity_mps": vector([0, np.nan, 0])},
        "wrong type code": {"type": 2}, "type as text": {"type": "1"}, "old version": {"v": 1},
        "extra value": {"area_points": b"", "extra": 1},
        "long policy": {"policy": "x" * 40}, "unknown compute clock": {"compute_clock": "sundial"},
        "float cell id": {"cell_id": 1.0}, "bool timing": {"timings_ms": ["a", True]},
        "long timing name": {"timings_ms": ["a" * 40, 1.0]}, "negative stamp": {"stamp_ns": -1},
        "timings as a map": {"timings_ms": {"compute_ms": 1.0}}, "timing code out of range": {"timings_ms": [11, 1.0]},
        "timing twice": {"timings_ms": [0, 1.0, "compute_ms", 2.0]}, "odd timings": {"timings_ms": [0]},
        "policy code out of range": {"policy": 9}, "compute clock code out of range": {"compute_clock": 2},
        "policy by name": {"policy": "adamap"}, "unknown policy by name": {"policy": "adamap-x"},
        "short descriptor": {"objects": [[0] * 8]}, "no compute time": {"timings_ms": []}, "valid": {},
        "area points as text": {"area_points": "points"}, "area points": {"area_points": b"\x28\xb5"},
        "ego dead-reckoned": {"ego_pose": None, "ego_velocity_mps": None}, "pose without velocity": {"ego_velocity_mps": None},
    }
    cases = [(pack_fields(VehicleReport, {**wire, **change}), why) for why, change in changes.items()]
    cases.append((pack_fields(VehicleReport, {k: v for k, v in wire.items() if k != "cell_id"}), "no cell id"))
    cases.append((msgpack.packb({**wire, "type": "VehicleReport"}, use_bin_type=True), "the field map of version 1"))
    return cases + _fault_corpus()


def test_routing_fields_refuse_exactly_what_the_header_decoder_refuses():
    accepted = []
    for payload, why in _header_cases():
        try:
            header = VehicleReport.decode_header(payload)
        except SchemaError:
            with pytest.raises(SchemaError):
                routing_fields(payload)
            continue
        fields = routing_fields(payload)
        accepted.append(why)
        assert (fields.vehicle_id, fields.frame, fields.stamp_ns) == (header.vehicle_id, header.frame, header.stamp_ns), why
        if header.reckoned:
            assert fields.pose is None and fields.velocity_mps is None, why
        else:
            assert fields.position_m == (float(header.ego_pose[0]), float(header.ego_pose[1])), why
            assert fields.speed_mps == float(np.hypot(*header.ego_velocity_mps[:2].astype(float))), why
        assert fields.compute_ms == header.timings_ms.get("compute_ms", 0.0), why
    assert sorted(accepted) == ["area points", "ego dead-reckoned", "no compute time", "policy by name", "unknown policy by name",
                                "valid"]


def test_a_report_without_its_pose_is_routed_where_the_last_pose_dead_reckons_it():
    emulator = _emulator()
    rng = np.random.default_rng(4)
    first = sample_report(rng, objects=1, vehicle_id=3, frame=0)
    first.ego_pose, first.ego_velocity_mps = np.array([100.0, 50.0, 2.0, 0.0, 0.0, 0.3]), np.array([10.0, -5.0, 0.0])
    key = keys.vehicle_descriptors(3)
    orphan = sample_report(rng, objects=1, vehicle_id=3, frame=2)
    orphan.ego_pose = orphan.ego_velocity_mps = None
    assert emulator.check(key, orphan.encode()) is None and emulator.refusals.total == 1  # no pose of vehicle 3 yet
    assert emulator.check(key, first.encode()).position_m == (100.0, 50.0)
    orphan.stamp_ns = first.stamp_ns + 300_000_000
    fields = emulator.check(key, orphan.encode())
    assert fields.position_m == pytest.approx((103.0, 48.5), abs=1e-4) and fields.speed_mps == pytest.approx(np.hypot(10, 5))
    assert emulator.route(key, orphan.encode()) is not None and emulator.refusals.total == 1


def _outcome(decode, payload):
    """What a decoder makes of `payload`: its wire form back (equal values), or its refusal."""
    try:
        got = decode(payload)
    except SchemaError as error:
        return "refused", str(error)
    report, columns = got if isinstance(got, tuple) else (got, None)
    extra = None if columns is None else (columns.center_m.tolist(), columns.attributes.tolist(), columns.shapes,
                                          columns.track_id.tolist(), columns.stamp_ns.tolist())
    return report.encode(), extra


def test_the_fast_report_decoder_decides_as_the_full_validation(monkeypatch):
    rng = np.random.default_rng(11)
    valid = [sample_report(rng, objects=k, vehicle_id=k, frame=k).encode() for k in range(4)]
    payloads = [payload for payload, _ in _header_cases()] + valid
    decoders = ("decode", "decode_header", "decode_columns")
    for payload in valid:  # the fast path is the one taken for a well-formed report
        for options in ({}, {"header_only": True}, {"columns": True}):
            assert VehicleReport._decode_fast(msgpack.unpackb(payload, raw=False), **options) is not None
    fast = {name: [_outcome(getattr(VehicleReport, name), p) for p in payloads] for name in decoders}
    monkeypatch.setattr(VehicleReport, "_decode_fast", classmethod(lambda cls, data, **options: None))
    full = {name: [_outcome(getattr(VehicleReport, name), p) for p in payloads] for name in decoders}
    for name in decoders:  # the same values, or the same refusal (the fast path leaves what it doubts to the full one)
        for got, want, payload in zip(fast[name], full[name], payloads):
            assert got == want, (name, payload[:40])
    assert sum(outcome[0] != "refused" for outcome in full["decode"]) >= 8  # valid ones among them


def _start_realtime(bus, emulator):
    """A real-time loop serving `bus` on a thread: (the loop, its thread, the delivered reports' inbox)."""
    out = bus.subscribe(keys.cell_delivered_uplink(0))
    raw, ticks = bus.subscribe(keys.all_vehicle_descriptors()), bus.subscribe(keys.clock())
    loop = RealTime(bus, emulator)
    thread = threading.Thread(target=loop.serve, args=(raw, ticks), kwargs={"poll_s": 0.01, "stopped": stopped}, daemon=True)
    thread.start()
    return loop, thread, out


def test_realtime_holds_a_burst_and_accounts_for_its_lateness():
    rng = np.random.default_rng(8)
    payloads = [sample_report(rng, objects=4, vehicle_id=v).encode() for v in range(30)]
    with MemoryBus() as bus:
        loop, thread, out = _start_realtime(bus, _emulator())
        sent = {}
        for v, payload in enumerate(payloads):
            sent[v] = time.monotonic_ns()
            bus.put(keys.vehicle_descriptors(v), payload)
        got = [out.get(timeout_s=5) for _ in payloads]
        bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
        thread.join(5)
    assert not thread.is_alive() and all(got)
    for sample in got:
        message = DeliveredReport.decode(sample.payload)
        assert (sample.received_ns - sent[message.vehicle_id]) / 1e6 >= message.delay_ms * 0.9
        assert message.delay_ms >= loop.emulator.model.min_delay_ms(message.size_bytes) - 1e-9
    lateness = loop.lateness()
    assert lateness["reports"] == 30 and lateness["admissions"] >= 1
    assert lateness["reports_per_admission"] * lateness["admissions"] == pytest.approx(30)  # every report admitted once



def test_the_realtime_loop_counts_refusals_and_keeps_serving():
    rng = np.random.default_rng(9)
    good = [sample_report(rng, objects=2, vehicle_id=v).encode() for v in range(4)]
    with MemoryBus() as bus:
        loop, thread, out = _start_realtime(bus, _emulator())
        bus.put(keys.vehicle_descriptors(0), b"\x93not a report")
        bus.put(keys.vehicle_descriptors(7), good[1])  # vehicle 1's report on vehicle 7's key
        for v, payload in enumerate(good):
            bus.put(keys.vehicle_descriptors(v), payload)
        got = [out.get(timeout_s=10) for _ in good]
        time.sleep(0.05)
        bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
        thread.join(10)
    assert not thread.is_alive() and all(got)
    assert sorted(DeliveredReport.decode(g.payload).vehicle_id for g in got) == [0, 1, 2, 3]
    assert loop.emulator.refusals.total == 2 and loop.emulator.delivered + loop.emulator.lost == 4


def test_a_realtime_emulator_process_delivers_each_report_no_earlier_than_its_delay():
    """A real emulator process (the router, real-time clock): every report comes back, none before
    its send time plus the delay the emulator attached (its arrival is the router's stamp)."""
    result = measure_overhead(ues=5, rate_hz=10.0, seconds=1.0, objects=2)
    assert result["messages_sent"] == 50 and result["messages_delivered"] >= 45  # HARQ may lose one
    assert result["overhead_ms"]["min"] >= -0.5  # realtime against monotonic, converted once per pull
    assert result["uplink_hop_ms"]["p50"] >= -0.5  # the router stamps a report after it was put
    assert result["emulator_late_ms"]["p50"] is not None  # the emulator wrote its real-time summary
    for who in ("emulator_scheduling", "driver_scheduling"):  # (what each ran under, whether permitted or not)
        assert result[who].startswith(("SCHED_RR", "normal (SCHED_RR")), result[who]
