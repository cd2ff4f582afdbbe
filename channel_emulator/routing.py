"""The fields of a raw VehicleReport that the channel emulator reads, decoded and validated.

The emulator routes a report by its vehicle, position and speed (and, in lock-step, its sensing
stamp and compute time) and labels what it delivers with the vehicle and frame; it forwards the
bytes untouched, and the edge decodes and validates the whole report. So only these fields are
decoded here, each checked against the bounds of `VehicleReport.SPEC`, with the envelope
(version, type) and the shape of the object list, as `VehicleReport.decode_header` checks them:
a few microseconds where decoding the whole header costs several times more, on the path that
fixes each report's delivery time.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import msgpack

from adamap.schema import MAX_MESSAGE_BYTES, MAX_OBJECTS, SCHEMA_VERSION, SchemaError, VehicleReport

_WHERE = "VehicleReport"
_SPEC = VehicleReport.SPEC
_UNPACKERS = {(dtype, length): struct.Struct(f"<{length}{code}") for dtype, code in (("float32", "f"), ("float64", "d"))
              for length in (3, 6)}
_ONLY_LISTS, _ONLY_NINE = {list}, {9}


class RoutingFields(NamedTuple):
    """What the channel model needs of a report."""

    vehicle_id: int
    """The sending vehicle."""
    frame: int
    """The report's frame."""
    position_m: tuple[float, float]
    """Ego position (x, y), world frame, metres."""
    speed_mps: float
    """Ground speed from the ego velocity's x and y, m/s."""
    stamp_ns: int
    """Sensing timestamp."""
    compute_ms: float
    """The vehicle's measured compute time (timings_ms["compute_ms"], 0 if absent)."""


def routing_fields(payload: bytes) -> RoutingFields:
    """Read and check the routing fields of an encoded VehicleReport; SchemaError if malformed."""
    if not isinstance(payload, (bytes, bytearray, memoryview)) or len(payload) > MAX_MESSAGE_BYTES:
        raise SchemaError(f"{_WHERE}: payload must be bytes of at most {MAX_MESSAGE_BYTES}")
    try:
        data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as error:  # msgpack raises several types for malformed input
        raise SchemaError(f"{_WHERE}: not valid msgpack ({type(error).__name__}: {str(error)[:80]})") from None
    if not isinstance(data, dict) or data.get("v") != SCHEMA_VERSION or data.get("type") != _WHERE:
        raise SchemaError(f"{_WHERE}: not a version {SCHEMA_VERSION} VehicleReport map")
    objects = data.get("objects")
    if not (type(objects) is list and len(objects) <= MAX_OBJECTS and set(map(type, objects)) <= _ONLY_LISTS
            and set(map(len, objects)) <= _ONLY_NINE):
        raise SchemaError(f"{_WHERE}.objects: expected a list of at most {MAX_OBJECTS} descriptor arrays")
    pose = _vector(data.get("ego_pose"), "ego_pose")
    velocity = _vector(data.get("ego_velocity_mps"), "ego_velocity_mps")
    timings = data.get("timings_ms")
    compute_ms = timings.get("compute_ms", 0.0) if type(timings) is dict else None
    return RoutingFields(
        _integer(data.get("vehicle_id"), "vehicle_id"), _integer(data.get("frame"), "frame"), (pose[0], pose[1]),
        math.hypot(velocity[0], velocity[1]), _integer(data.get("stamp_ns"), "stamp_ns"), _compute_ms(compute_ms),
    )


def _integer(value, name: str) -> int:
    spec = _SPEC[name]
    if type(value) is not int or not spec.lo <= value <= spec.hi:
        raise SchemaError(f"{_WHERE}.{name}: expected an integer in [{spec.lo}, {spec.hi}], got {str(value)[:40]}")
    return value


def _compute_ms(value) -> float:
    spec = _SPEC["timings_ms"]
    if type(value) not in (int, float) or not spec.lo <= value <= spec.hi:  # NaN fails too
        raise SchemaError(f"{_WHERE}.timings_ms.compute_ms: expected a number in [{spec.lo}, {spec.hi}], got {str(value)[:40]}")
    return float(value)


def _vector(value, name: str) -> tuple[float, ...]:
    """The values of the 1-D array map `name` (dtype, length, finite, bounds of its spec)."""
    spec = _SPEC[name]
    length = spec.shape[0]
    if type(value) is not dict or value.get("dtype") not in spec.dtypes or value.get("shape") != [length]:
        raise SchemaError(f"{_WHERE}.{name}: expected a ({length},) array of {' or '.join(spec.dtypes)}")
    data, unpacker = value.get("data"), _UNPACKERS[value["dtype"], length]
    if type(data) is not bytes or len(data) != unpacker.size:
        raise SchemaError(f"{_WHERE}.{name}: {len(data) if isinstance(data, bytes) else 'no'} data bytes for ({length},)")
    values = unpacker.unpack(data)
    if not (all(map(math.isfinite, values)) and spec.lo <= min(values) and max(values) <= spec.hi):
        raise SchemaError(f"{_WHERE}.{name}: values not finite or out of [{spec.lo}, {spec.hi}]")
    return values
