"""The fields of a raw VehicleReport that fix its delivery time, read before the rest is validated.

The emulator needs a report's vehicle, position and speed (and, in lock-step, its sensing stamp
and compute time) the moment it arrives; validating the whole header costs several times more
and waits until the report is held (`Emulator.finish`), where a report that fails is refused
and never delivered. These fields are checked here against the same `VehicleReport.SPEC` bounds.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import msgpack

from adamap.schema import MAX_MESSAGE_BYTES, MAX_STAMP_NS, MAX_VEHICLE_ID, SCHEMA_VERSION, Arr, NumMap, SchemaError, VehicleReport

_WHERE = "VehicleReport"
_FORMATS = {"float32": "f", "float64": "d"}


@dataclass(frozen=True)
class RoutingFields:
    """What the channel model needs of a report."""

    vehicle_id: int
    """The sending vehicle."""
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
    pose = _vector(data.get("ego_pose"), VehicleReport.SPEC["ego_pose"], "ego_pose")
    velocity = _vector(data.get("ego_velocity_mps"), VehicleReport.SPEC["ego_velocity_mps"], "ego_velocity_mps")
    timings = data.get("timings_ms")
    compute_ms = timings.get("compute_ms", 0.0) if isinstance(timings, dict) else None
    return RoutingFields(
        vehicle_id=_integer(data.get("vehicle_id"), MAX_VEHICLE_ID, "vehicle_id"),
        position_m=(pose[0], pose[1]),
        speed_mps=math.hypot(velocity[0], velocity[1]),
        stamp_ns=_integer(data.get("stamp_ns"), MAX_STAMP_NS, "stamp_ns"),
        compute_ms=_number(compute_ms, VehicleReport.SPEC["timings_ms"], "timings_ms.compute_ms"),
    )


def _integer(value, hi: int, name: str) -> int:
    if type(value) is not int or not 0 <= value <= hi:
        raise SchemaError(f"{_WHERE}.{name}: expected an integer in [0, {hi}], got {str(value)[:40]}")
    return value


def _number(value, spec: NumMap, name: str) -> float:
    if type(value) not in (int, float) or not spec.lo <= value <= spec.hi:  # NaN fails too
        raise SchemaError(f"{_WHERE}.{name}: expected a number in [{spec.lo}, {spec.hi}], got {str(value)[:40]}")
    return float(value)


def _vector(value, spec: Arr, name: str) -> tuple[float, ...]:
    """The values of a 1-D array map of `spec` (dtype, length, finite, bounds)."""
    length = spec.shape[0]
    if not isinstance(value, dict) or value.get("dtype") not in spec.dtypes or value.get("shape") != [length]:
        raise SchemaError(f"{_WHERE}.{name}: expected a ({length},) array of {' or '.join(spec.dtypes)}")
    data, code = value.get("data"), _FORMATS[value["dtype"]]
    if not isinstance(data, bytes) or len(data) != length * struct.calcsize(code):
        raise SchemaError(f"{_WHERE}.{name}: {len(data) if isinstance(data, bytes) else 'no'} data bytes for ({length},)")
    values = struct.unpack(f"<{length}{code}", data)
    if not all(spec.lo <= v <= spec.hi for v in values):  # NaN fails too
        raise SchemaError(f"{_WHERE}.{name}: values not finite or out of [{spec.lo}, {spec.hi}]")
    return values
