"""The header of a raw VehicleReport, checked as `VehicleReport.decode_header` checks it, in a few
microseconds: what the channel emulator routes a report by.

The emulator needs a report's vehicle, position and speed (and, in lock-step, its sensing stamp
and compute time) the moment it arrives, and labels what it delivers with the vehicle and frame;
it forwards the bytes untouched and the edge decodes the descriptors. `routing_fields` refuses
exactly what `decode_header` refuses (the positional envelope, missing fields and extra values,
every header field against its `VehicleReport.SPEC` entry, the object list's shape), with checks built once
from that table, and returns only the fields the emulator uses instead of a `VehicleReport`:
about a third of the cost, on the path that fixes each report's delivery time.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import msgpack

from adamap.schema import (
    MAX_MESSAGE_BYTES,
    MAX_OBJECTS,
    SCHEMA_VERSION,
    Arr,
    Blob,
    Descriptors,
    EgoStates,
    IntList,
    Num,
    NumMap,
    Packed,
    RowShapes,
    SchemaError,
    Text,
    VehicleReport,
    _check_coded_map,
    _check_text,
    _row_shape_arrays,
)

_WHERE = "VehicleReport"
_NAMES = VehicleReport.field_names()
_MAX_VALUES = 2 + len(_NAMES)
_FORMATS = {"float16": "e", "float32": "f", "float64": "d", "int8": "b", "int16": "h", "int32": "i", "int64": "q", "uint8": "B"}
_ONLY_LISTS, _ONLY_NINE = {list}, {9}


class RoutingFields(NamedTuple):
    """What the channel emulator reads of a report."""

    vehicle_id: int
    """The sending vehicle."""
    frame: int
    """The report's frame."""
    pose: tuple[float, ...] | None
    """Ego pose [x, y, z, roll, pitch, yaw], world frame; None where the report leaves it to
    dead reckoning (`with_ego` fills it in)."""
    velocity_mps: tuple[float, ...] | None
    """Ego velocity (x, y, z), m/s; None with `pose`."""
    stamp_ns: int
    """Sensing timestamp."""
    compute_ms: float
    """The vehicle's measured compute time (timings_ms["compute_ms"], 0 if absent)."""

    @property
    def position_m(self) -> tuple[float, float]:
        """Ego position (x, y), world frame, metres."""
        return self.pose[0], self.pose[1]

    @property
    def speed_mps(self) -> float:
        """Ground speed from the ego velocity's x and y, m/s."""
        return math.hypot(self.velocity_mps[0], self.velocity_mps[1])

    def with_ego(self, egos: EgoStates) -> RoutingFields:
        """These fields with the ego state the report stands for (its own, or dead-reckoned from
        the vehicle's last one in `egos`, which keeps the reference); SchemaError if it has none."""
        pose, velocity = egos.resolve(self.vehicle_id, self.stamp_ns, self.pose, self.velocity_mps)
        return self._replace(pose=pose, velocity_mps=velocity)


def routing_fields(payload: bytes) -> RoutingFields:
    """Check the header of an encoded VehicleReport and read its routing fields; SchemaError if malformed."""
    if not isinstance(payload, (bytes, bytearray, memoryview)) or len(payload) > MAX_MESSAGE_BYTES:
        raise SchemaError(f"{_WHERE}: payload must be bytes of at most {MAX_MESSAGE_BYTES}")
    try:
        data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as error:  # msgpack raises several types for malformed input
        raise SchemaError(f"{_WHERE}: not valid msgpack ({type(error).__name__}: {str(error)[:80]})") from None
    if type(data) is not list or not 2 <= len(data) <= _MAX_VALUES or data[0] != SCHEMA_VERSION \
            or type(data[1]) is not int or data[1] != VehicleReport.TYPE_CODE:
        raise SchemaError(f"{_WHERE}: not a version {SCHEMA_VERSION} VehicleReport array of at most {_MAX_VALUES} values")
    given = data[2:]
    values = {name: check(given[i]) if i < len(given) and given[i] is not None else _missing(name)
              for i, (name, check) in enumerate(_CHECKS)}
    pose, velocity = values["ego_pose"], values["ego_velocity_mps"]
    if (pose is None) != (velocity is None):
        raise SchemaError(f"{_WHERE}: ego_pose and ego_velocity_mps travel together or not at all (dead-reckoned)")
    return RoutingFields(values["vehicle_id"], values["frame"], pose, velocity, values["stamp_ns"],
                         values["timings_ms"].get("compute_ms", 0.0))


def _missing(name: str):
    if name in VehicleReport.OPTIONAL:
        return None
    raise SchemaError(f"{_WHERE}: missing field {name!r}")


def _fail(name: str, what: str) -> SchemaError:
    return SchemaError(f"{_WHERE}.{name}: {what}")


def _number_check(name: str, spec: Num):
    lo, hi, kinds = spec.lo, spec.hi, ((int,) if spec.integer else (int, float))

    def check(value):
        if type(value) not in kinds or not lo <= value <= hi:  # NaN fails too; bool is not int here
            raise _fail(name, f"expected {'an integer' if spec.integer else 'a number'} in [{lo}, {hi}], got {str(value)[:40]}")
        return value
    return check


def _text_check(name: str, spec: Text):
    """The schema's own text check (a string, or a codebook index): already a few comparisons."""
    where = f"{_WHERE}.{name}"
    return lambda value: _check_text(spec, value, where)


def _map_check(name: str, spec: NumMap):
    lo, hi = spec.lo, spec.hi
    if spec.codes:  # a flat list [name or code, number, ...]: the schema's check, fast on the common form
        where = f"{_WHERE}.{name}"
        return lambda value: _check_coded_map(spec, value, where)

    def check(value):
        if not (type(value) is dict and len(value) <= spec.max_len and all(type(key) is str and len(key) <= 32 for key in value)
                and all(type(number) in (int, float) and lo <= number <= hi for number in value.values())):  # NaN fails too
            raise _fail(name, f"expected a map of at most {spec.max_len} numbers in [{lo}, {hi}]")
        return {key: float(number) for key, number in value.items()}
    return check


def _vector_check(name: str, spec: Arr):
    """A 1-D array map of `spec` (dtype, length, finite values within its bounds)."""
    if len(spec.shape) != 1 or spec.shape[0] is None:
        raise TypeError(f"routing: {name} is not a fixed-length vector")
    length = spec.shape[0]
    unpackers = {dtype: struct.Struct(f"<{length}{_FORMATS[dtype]}") for dtype in spec.dtypes}

    def check(value):
        unpacker = unpackers.get(value.get("dtype")) if type(value) is dict and len(value) == 3 else None
        shape = value.get("shape") if unpacker else None
        if unpacker is None or type(shape) is not list or len(shape) != 1 or type(shape[0]) is not int or shape[0] != length \
                or type(value.get("data")) is not bytes:
            raise _fail(name, f"expected a ({length},) array map of {' or '.join(spec.dtypes)}")
        if len(value["data"]) != unpacker.size:
            raise _fail(name, f"{len(value['data'])} data bytes for ({length},)")
        values = unpacker.unpack(value["data"])
        if not (all(map(math.isfinite, values)) and spec.lo <= min(values) and max(values) <= spec.hi):
            raise _fail(name, f"values not finite or out of [{spec.lo}, {spec.hi}]")
        return values
    return check


def _packed_check(name: str, spec: Packed):
    """`spec.length` float32 values as raw bytes, finite and within its bounds."""
    unpacker = struct.Struct(f"<{spec.length}f")

    def check(value):
        if type(value) is not bytes or len(value) != unpacker.size:
            raise _fail(name, f"expected {unpacker.size} bytes ({spec.length} float32)")
        values = unpacker.unpack(value)
        if not (all(map(math.isfinite, values)) and spec.lo <= min(values) and max(values) <= spec.hi):
            raise _fail(name, f"values not finite or out of [{spec.lo}, {spec.hi}]")
        return values
    return check


def _objects_check(name: str, spec: Descriptors):
    def check(value):
        if not (type(value) is list and len(value) <= MAX_OBJECTS and set(map(type, value)) <= _ONLY_LISTS
                and set(map(len, value)) <= _ONLY_NINE):
            raise _fail(name, f"expected a list of at most {MAX_OBJECTS} descriptor arrays")
        return value
    return check


def _blob_check(name: str, spec: Blob):
    def check(value):
        if type(value) is not bytes or len(value) > spec.max_len:
            raise _fail(name, f"expected bytes, at most {spec.max_len}")
        return value
    return check


def _int_list_check(name: str, spec: IntList):
    lo, hi = spec.lo, spec.hi

    def check(value):
        if not (type(value) is list and len(value) <= spec.max_len and all(type(number) is int and lo <= number <= hi for number in value)):
            raise _fail(name, f"expected a list of at most {spec.max_len} integers in [{lo}, {hi}]")
        return value
    return check


def _row_shapes_check(name: str, spec: RowShapes):
    def check(value):
        if not _row_shape_arrays(value):
            raise _fail(name, f"expected a list of at most {MAX_OBJECTS} 5-item arrays")
        return value
    return check


_CHECKERS = {Num: _number_check, Text: _text_check, NumMap: _map_check, Arr: _vector_check, Packed: _packed_check,
             Descriptors: _objects_check, Blob: _blob_check, IntList: _int_list_check, RowShapes: _row_shapes_check}
_CHECKS = tuple((name, _CHECKERS[type(VehicleReport.SPEC[name])](name, VehicleReport.SPEC[name])) for name in _NAMES)
"""One check per header field, from `VehicleReport.SPEC` (a spec kind this module does not know fails here, at import)."""
