"""A corpus of bad messages for every key the agents subscribe: malformed msgpack, wrong types,
NaN and infinities, huge arrays, absurd counts, wrong version, unknown fields, envelopes that
disagree with their key or their inner report.

Each entry is (key, payload, why). None of them is a valid message of its key: every decoder
must refuse each one (SchemaError inside, a `refused.jsonl` row outside) and nothing must change.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

from adamap import keys
from adamap.schema import MAX_MESSAGE_BYTES, DeliveredReport, MapUpdate, Tick, VehicleReport, pack_fields, wire_fields
from adamap.testing.messages import sample_report, sample_update


def _wire(message) -> dict:
    return wire_fields(type(message), message.encode())


def _packer(cls):
    """Packs a wire form by field name as `cls` lays it out (see `pack_fields`)."""
    return lambda wire: pack_fields(cls, wire)


def _array(values, dtype="<f8") -> dict:
    data = np.asarray(values, dtype=dtype)
    return {"dtype": np.dtype(dtype).name, "shape": list(data.shape), "data": data.tobytes()}


def generic(cls, valid: bytes) -> list[tuple[bytes, str]]:
    """Malformations that apply to any message, made from one valid encoding of it."""
    wire, _pack = wire_fields(cls, valid), _packer(cls)
    rng = np.random.default_rng(7)
    return [
        (b"", "empty payload"),
        (b"\xc1", "reserved msgpack byte"),
        (valid[: len(valid) // 2], "truncated message"),
        (rng.bytes(300), "random bytes"),
        (msgpack.packb({"v": 1} if cls.TYPE_CODE else [1, 2, 3]), "a map, not an array" if cls.TYPE_CODE else "a list, not a map"),
        (_pack({**wire, "v": 99}), "wrong schema version"),
        (_pack({k: v for k, v in wire.items() if k != "v"}), "no version"),
        (_pack({**wire, "type": "Nope"}), "wrong message type"),
        (_pack({**wire, "unexpected": 1}), "unknown field"),
        (_pack({**wire, "frame": "seven"}), "string where an integer belongs"),
        (_pack({**wire, "frame": -3}), "negative frame"),
        (_pack({**wire, "frame": 2**40}), "frame out of range"),
        (_pack({**wire, "frame": math.nan}), "NaN frame"),
        (msgpack.packb({1: 2}, use_bin_type=True), "integer map key"),
    ]


def vehicle_report_corpus(vehicle_id: int, frame: int, *, oversize: bool = False) -> list[tuple[bytes, str]]:
    _pack = _packer(VehicleReport)
    report = sample_report(np.random.default_rng(frame), objects=3, vehicle_id=vehicle_id, frame=frame)
    valid = report.encode()
    wire = _wire(report)
    objects = wire["objects"]
    return generic(VehicleReport, valid) + [
        (_pack({**wire, "ego_pose": np.full(6, math.nan, "<f4").tobytes()}), "NaN pose"),
        (_pack({**wire, "ego_pose": np.full(6, math.inf, "<f4").tobytes()}), "infinite pose"),
        (_pack({**wire, "ego_pose": np.zeros(6, "<f8").tobytes()}), "pose in float64 bytes"),
        (_pack({**wire, "ego_pose": _array([0.0] * 6)}), "pose as an array map"),
        (_pack({**wire, "timings_ms": {"compute_ms": math.inf}}), "infinite timing"),
        (_pack({**wire, "timings_ms": {"compute_ms": -1.0}}), "negative timing"),
        (_pack({**wire, "objects": [objects[0]] * 5000 if objects else [0] * 5000}), "absurd object count"),
        (_pack({**wire, "objects": "none"}), "objects not a list"),
        (_pack({**wire, "vehicle_id": 2**40}), "vehicle id out of range"),
        (b"\x91" * 200_000 + b"\xc0", "deeply nested msgpack"),
    ] + ([(valid + b"\0" * (MAX_MESSAGE_BYTES + 1 - len(valid)), "oversize message")] if oversize else [])


def delivered_corpus(vehicle_id: int, frame: int) -> list[tuple[bytes, str]]:
    _pack = _packer(DeliveredReport)
    inner = sample_report(np.random.default_rng(frame), objects=2, vehicle_id=vehicle_id, frame=frame).encode()
    envelope = DeliveredReport(vehicle_id=vehicle_id, frame=frame, size_bytes=len(inner), delay_ms=10.0,
                               delay_parts_ms={"transmission_ms": 10.0}, sinr_db=5.0, rate_bps=1e6, lost=False,
                               report=inner, cell_id=0)
    wire = _wire(envelope)
    other = sample_report(np.random.default_rng(1), objects=1, vehicle_id=vehicle_id + 1, frame=frame).encode()
    return generic(DeliveredReport, envelope.encode()) + [
        (_pack({**wire, "delay_ms": math.nan}), "NaN delay"),
        (_pack({**wire, "delay_ms": math.inf}), "infinite delay"),
        (_pack({**wire, "lost": "no"}), "string flag"),
        (_pack({**wire, "report": inner[:40]}), "inner report truncated"),
        (_pack({**wire, "report": b"\xc1" * 64}), "inner report not msgpack"),
        (_pack({**wire, "report": other}), "inner report of another vehicle"),
        (_pack({**wire, "vehicle_id": vehicle_id + 1000}), "envelope of a vehicle not in the key"),
        (_pack({**wire, "cell_id": 7}), "envelope of another cell"),
        (_pack({**wire, "delay_parts_ms": {"transmission_ms": math.nan}}), "NaN delay part"),
    ]


def tick_corpus(frame: int) -> list[tuple[bytes, str]]:
    _pack = _packer(Tick)
    tick = Tick(frame=frame, stamp_ns=frame * 100_000_000, run_id="fuzz")
    wire = _wire(tick)
    return generic(Tick, tick.encode()) + [
        (_pack({**wire, "stamp_ns": math.inf}), "infinite stamp"),
        (_pack({**wire, "run_id": "x" * 100_000}), "huge run id"),
        (_pack({**wire, "stop": "yes"}), "string stop flag"),
    ]


def map_update_corpus(frame: int) -> list[tuple[bytes, str]]:
    _pack = _packer(MapUpdate)
    update = sample_update(np.random.default_rng(frame), objects=2, kind="delta")
    wire = _wire(update)
    first = wire["objects"][0]
    return generic(MapUpdate, update.encode()) + [
        (_pack({**wire, "objects": [{**first, "center_m": _array([math.nan] * 3)}]}), "NaN centre"),
        (_pack({**wire, "objects": [{**first, "yaw_rad": math.inf}]}), "infinite yaw"),
        (_pack({**wire, "objects": [{**first, "shape_points": {"dtype": "float16", "shape": [10**8, 3], "data": b""}}]}), "huge shape claimed"),
        (_pack({**wire, "objects": [{"object_id": i} for i in range(9000)]}), "absurd object count"),
        (_pack({**wire, "removed": [-1]}), "negative removed id"),
        (_pack({**wire, "kind": "everything"}), "unknown update kind"),
        (_pack({**wire, "objects": [{**first, "label": "spaceship"}]}), "unknown label"),
    ]


def corpus(*, vehicle_id: int, frame: int, oversize: bool = False) -> list[tuple[str, bytes, str]]:
    """Every bad message of one round, by key, aimed at `frame` and at a real vehicle."""
    out = []
    for vid in [vehicle_id]:
        out += [(keys.vehicle_descriptors(vid), p, why) for p, why in vehicle_report_corpus(vid, frame, oversize=oversize)]
        out += [(keys.delivered_uplink(0, vid), p, why) for p, why in delivered_corpus(vid, frame)]
    out += [(keys.clock(), p, why) for p, why in tick_corpus(frame)]
    out += [(keys.map_updates(), p, why) for p, why in map_update_corpus(frame)]
    return out
