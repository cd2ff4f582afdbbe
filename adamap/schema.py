"""Wire messages of adamap and their msgpack codec.

Every message is a msgpack map with a version field ``"v"``, except the one that crosses the
radio: a `VehicleReport` is a msgpack array ``[v, type code, field, ...]`` in field order (its
numbers in float32, its pose and velocity as raw float32 bytes, the names it carries as codes
of a codebook), since every byte of it is airtime on a 200 kHz uplink. Arrays travel as a map
``{"dtype", "shape", "data"}`` with the raw little-endian bytes. `wire_fields` and
`pack_fields` show any message's wire form by field name. Decoding validates every field (type,
finite numbers, bounds, array sizes, counts, total size) and raises `SchemaError`, whose message
says what is wrong and where, for anything else; it never raises another exception type.
The encoded byte size of a `VehicleReport` is what the channel counts.

Field names and meanings follow Autoware's ``DetectedObject`` where they overlap:
``existence_probability``, ``classification`` (label) with ``label_probability``, the pose
(``center_m``, ``yaw_rad``) with covariance (``kalman_covariance``), and the shape (``size_m``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import msgpack
import numpy as np

SCHEMA_VERSION = 6
MAX_MESSAGE_BYTES = 16 * 1024 * 1024
MAX_OBJECTS = 1024
MAX_POINTS = 65536
MAX_VEHICLE_ID = 2**31 - 1
MAX_STAMP_NS = 2**63 - 1
LABELS = ("unknown", "sedan", "suv", "van", "truck", "bus")
SHAPE_CODECS = ("none", "vae-float16", "vae-int8", "zstd-float32", "zstd-int16")
MAP_OBJECT_STATES = ("tentative", "confirmed", "lost")
UPDATE_KINDS = ("delta", "snapshot")
COMPUTE_CLOCKS = ("thread_cpu", "wall")
POLICY_CODES = ("adamap", "adamap-lite", "adamap-reuse", "vips", "where2comm", "no-represent", "no-select", "no-track",
                "no-adapt")
"""The systems a report names by code (a one-byte index) rather than by string; any other name
travels as its string."""
TIMING_CODES = ("compute_ms", "objects_detected", "used_tracking", "localize_ms", "detect_ms", "track_ms",
                "localize_cpu_ms", "control_ms", "select_ms", "optimise_ms", "encode_ms")
"""The timing names a report's `timings_ms` carries by code; any other name travels as its string."""
_DTYPES = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8")
_WIRE_DTYPES = {name: np.dtype(name).newbyteorder("<") for name in _DTYPES}
_DTYPE_NAMES = {np.dtype(name): name for name in _DTYPES}


class SchemaError(ValueError):
    """A message that does not follow the adamap wire schema."""


# ---------------------------------------------------------------------------------------------
# Field specifications: one small declarative table per message, one validator for all.


@dataclass(frozen=True)
class Num:
    """A finite number in [lo, hi]; integer when `integer`."""

    lo: float = -1e12
    hi: float = 1e12
    integer: bool = False


@dataclass(frozen=True)
class Text:
    """A string, one of `choices` when given, at most `max_len` characters. With a codebook
    `codes`, a string in it travels as its index there (one byte), any other as the string."""

    choices: tuple[str, ...] = ()
    max_len: int = 64
    codes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Arr:
    """A numpy array of one of `dtypes` whose shape matches `shape` (None = any length)."""

    shape: tuple[int | None, ...]
    dtypes: tuple[str, ...] = ("float32", "float64")
    lo: float = -1e7
    hi: float = 1e7
    max_len: int = MAX_POINTS


@dataclass(frozen=True)
class Packed:
    """A fixed-length float vector that travels as `length` little-endian float32 values in one
    bytes field (4 * length bytes, no dtype or shape); it decodes to float64."""

    length: int
    lo: float = -1e7
    hi: float = 1e7


@dataclass(frozen=True)
class Blob:
    """Raw bytes of at most `max_len`."""

    max_len: int = MAX_MESSAGE_BYTES


@dataclass(frozen=True)
class Flag:
    """A boolean."""


@dataclass(frozen=True)
class NumMap:
    """A map from short names to finite numbers (e.g. timings in ms). With a codebook `codes`, it
    travels as a flat list [name, number, ...] in which a name in the codebook is its index."""

    lo: float = -1e9
    hi: float = 1e9
    max_len: int = 64
    codes: tuple[str, ...] = ()


@dataclass(frozen=True)
class ListOf:
    """A list of messages of type `item` (a Message subclass name, resolved late)."""

    item: str
    max_len: int = MAX_OBJECTS


@dataclass(frozen=True)
class IntList:
    """A list of integers in [lo, hi]."""

    lo: int = 0
    hi: int = 2**63 - 1
    max_len: int = MAX_OBJECTS * 4


def _fail(where: str, what: str) -> SchemaError:
    return SchemaError(f"{where}: {what}")


def _check_num(spec: Num, value, where: str):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(where, f"expected a number, got {type(value).__name__}")
    if spec.integer and not isinstance(value, int):
        raise _fail(where, f"expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise _fail(where, f"not finite: {value!r}")
    if not spec.lo <= value <= spec.hi:
        raise _fail(where, f"{value!r} out of range [{spec.lo}, {spec.hi}]")
    return int(value) if spec.integer else float(value)


def _check_text(spec: Text, value, where: str):
    if spec.codes and type(value) is int:
        if not 0 <= value < len(spec.codes):
            raise _fail(where, f"code {value} is not one of 0..{len(spec.codes) - 1}")
        value = spec.codes[value]
    if not isinstance(value, str):
        raise _fail(where, f"expected a string, got {type(value).__name__}")
    if len(value) > spec.max_len:
        raise _fail(where, f"string longer than {spec.max_len}")
    if spec.choices and value not in spec.choices:
        raise _fail(where, f"{value!r} is not one of {', '.join(spec.choices)}")
    return value


def array_to_wire(array: np.ndarray) -> dict:
    """A numpy array as the schema's {dtype, shape, data} map (little-endian bytes)."""
    if array.dtype.byteorder == ">":
        array = array.astype(array.dtype.newbyteorder("<"))
    name = _DTYPE_NAMES.get(array.dtype)
    if name is None:
        raise SchemaError(f"array dtype {array.dtype.name} cannot travel (use one of {_DTYPES})")
    return {"dtype": name, "shape": list(array.shape), "data": array.tobytes()}


def _check_array(spec: Arr, value, where: str):
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise _fail(where, "expected an array map with keys dtype, shape, data")
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if dtype not in spec.dtypes:
        raise _fail(where, f"dtype {dtype!r} not allowed (expected one of {', '.join(spec.dtypes)})")
    if not isinstance(shape, list) or len(shape) != len(spec.shape):
        raise _fail(where, f"expected {len(spec.shape)} dimensions, got {shape!r}")
    for axis, (got, want) in enumerate(zip(shape, spec.shape)):
        if isinstance(got, bool) or not isinstance(got, int) or got < 0:
            raise _fail(where, f"bad length {got!r} on axis {axis}")
        if want is not None and got != want:
            raise _fail(where, f"axis {axis} has length {got}, expected {want}")
        if want is None and got > spec.max_len:
            raise _fail(where, f"axis {axis} has {got} entries, more than {spec.max_len}")
    if not isinstance(data, bytes):
        raise _fail(where, "array data must be bytes")
    itemsize = np.dtype(dtype).itemsize
    count = math.prod(shape)
    if len(data) != count * itemsize:
        raise _fail(where, f"{len(data)} data bytes for shape {shape} of {dtype}")
    array = np.frombuffer(data, dtype=_WIRE_DTYPES[dtype]).reshape(shape).astype(dtype)
    if count <= 32:  # small arrays: Python comparisons beat two numpy reductions (NaN fails both ways)
        lo, hi = spec.lo, spec.hi
        in_range = all(lo <= v <= hi for v in array.ravel().tolist())
    else:
        in_range = not array.size or (array.min() >= spec.lo and array.max() <= spec.hi)
    if not in_range:
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            raise _fail(where, "array holds NaN or infinity")
        raise _fail(where, f"array values out of range [{spec.lo}, {spec.hi}]")
    return array


def _check_packed(spec: Packed, value, where: str) -> np.ndarray:
    if not isinstance(value, bytes) or len(value) != 4 * spec.length:
        raise _fail(where, f"expected {4 * spec.length} bytes ({spec.length} float32), got "
                           f"{len(value) if isinstance(value, bytes) else type(value).__name__}")
    array = np.frombuffer(value, dtype="<f4").astype(np.float64)
    lo, hi = spec.lo, spec.hi
    if not all(lo <= v <= hi for v in array.tolist()):  # NaN fails too
        raise _fail(where, "holds NaN or infinity" if not np.isfinite(array).all() else f"values out of range [{lo}, {hi}]")
    return array


def _check_value(spec, value, where: str):
    if isinstance(spec, Num):
        return _check_num(spec, value, where)
    if isinstance(spec, Text):
        return _check_text(spec, value, where)
    if isinstance(spec, Arr):
        return _check_array(spec, value, where)
    if isinstance(spec, Packed):
        return _check_packed(spec, value, where)
    if isinstance(spec, Flag):
        if not isinstance(value, bool):
            raise _fail(where, f"expected true or false, got {type(value).__name__}")
        return value
    if isinstance(spec, Blob):
        if not isinstance(value, bytes):
            raise _fail(where, f"expected bytes, got {type(value).__name__}")
        if len(value) > spec.max_len:
            raise _fail(where, f"{len(value)} bytes, more than {spec.max_len}")
        return value
    if isinstance(spec, NumMap) and spec.codes:
        return _check_coded_map(spec, value, where)
    if isinstance(spec, NumMap):
        if not isinstance(value, dict) or len(value) > spec.max_len:
            raise _fail(where, f"expected a map of at most {spec.max_len} numbers")
        lo, hi = spec.lo, spec.hi
        if all(type(key) is str and len(key) <= 32 for key in value) and all(
                type(number) in (int, float) and lo <= number <= hi for number in value.values()):  # NaN fails too
            return {key: float(number) for key, number in value.items()}
        item = Num(spec.lo, spec.hi)
        return {
            _check_text(Text(max_len=32), key, f"{where} key"): _check_num(item, number, f"{where}.{key}")
            for key, number in value.items()
        }
    if isinstance(spec, IntList):
        if not isinstance(value, list) or len(value) > spec.max_len:
            raise _fail(where, f"expected a list of at most {spec.max_len} integers")
        item = Num(spec.lo, spec.hi, integer=True)
        return [_check_num(item, number, f"{where}[{i}]") for i, number in enumerate(value)]
    if isinstance(spec, Descriptors):
        return value
    if isinstance(spec, RowShapes):
        if not _row_shape_arrays(value):
            raise _fail(where, f"expected a list of at most {MAX_OBJECTS} 5-item arrays")
        return value
    if isinstance(spec, ListOf):
        if not isinstance(value, list):
            raise _fail(where, f"expected a list, got {type(value).__name__}")
        if len(value) > spec.max_len:
            raise _fail(where, f"{len(value)} items, more than {spec.max_len}")
        cls = _MESSAGES[spec.item]
        return [cls._from_wire(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise TypeError(f"unknown field spec {spec!r}")


def _check_coded_map(spec: NumMap, value, where: str) -> dict:
    """A codebook NumMap's flat list [name or code, number, ...] as {name: float}."""
    if not isinstance(value, list) or len(value) % 2 or len(value) > 2 * spec.max_len:
        raise _fail(where, f"expected a flat list of at most {spec.max_len} (name or code, number) pairs")
    names, numbers = value[0::2], value[1::2]
    lo, hi, codes = spec.lo, spec.hi, spec.codes
    if all(type(name) is int and 0 <= name < len(codes) for name in names) and all(
            type(number) in (int, float) and lo <= number <= hi for number in numbers):  # NaN fails too
        mapped = {codes[name]: float(number) for name, number in zip(names, numbers)}
    else:
        item, key = Num(lo, hi), Text(max_len=32, codes=codes)
        mapped = {}
        for i, (name, number) in enumerate(zip(names, numbers)):
            name = _check_text(key, name, f"{where}[{2 * i}]")
            mapped[name] = _check_num(item, number, f"{where}.{name}")
    if len(mapped) != len(names):
        raise _fail(where, "a name appears twice")
    return mapped


def coded_text(spec: Text, value: str):
    """The wire form of a string under `spec`: its index in the codebook, else itself."""
    return spec.codes.index(value) if value in spec.codes else value


def coded_map(spec: NumMap, values: dict) -> list:
    """The wire form of a codebook NumMap: [code or name, number, ...], integral numbers as ints."""
    flat = []
    for name, number in values.items():
        flat += [spec.codes.index(name) if name in spec.codes else name, _compact_number(number)]
    return flat


def _to_wire(value):
    if isinstance(value, np.ndarray):
        return array_to_wire(value)
    if isinstance(value, Message):
        return value._to_wire()
    if isinstance(value, list):
        if all(type(item) is int for item in value):
            return value
        return [_to_wire(item) for item in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


_MESSAGES: dict[str, type[Message]] = {}


class Message:
    """Base of every wire message: a dataclass with a SPEC table of field validators."""

    SPEC: ClassVar[dict[str, Any]] = {}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset()
    """Fields that may be absent (None); a delta carries only the attributes that changed."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        _MESSAGES[cls.__name__] = cls

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The dataclass's field names, in order (cached: `dataclasses.fields` is slow per call)."""
        names = cls.__dict__.get("_FIELD_NAMES")
        if names is None:
            names = tuple(f.name for f in fields(cls))
            cls._FIELD_NAMES = names
        return names

    def _to_wire(self) -> dict:
        wire = {}
        spec = self.SPEC
        for name in self.field_names():
            value = getattr(self, name)
            if value is not None:
                kind = spec.get(name)
                if type(kind) is Packed:
                    wire[name] = np.asarray(value, "<f4").tobytes()
                elif type(kind) is Text and kind.codes:
                    wire[name] = coded_text(kind, value)
                elif type(kind) is NumMap and kind.codes:
                    wire[name] = coded_map(kind, value)
                else:
                    wire[name] = _to_wire(value)
        return wire

    @classmethod
    def _from_wire(cls, data, where: str):
        if not isinstance(data, dict):
            raise _fail(where, f"expected a map, got {type(data).__name__}")
        unknown = [key for key in data if key not in cls.SPEC]
        if unknown:
            raise _fail(where, f"unknown field {str(unknown[0])[:40]!r}")
        values = {}
        for name, spec in cls.SPEC.items():
            if name not in data:
                if name in cls.OPTIONAL:
                    values[name] = None
                    continue
                raise _fail(where, f"missing field {name!r}")
            values[name] = _check_value(spec, data[name], f"{where}.{name}")
        return cls(**values)


class Envelope(Message):
    """A top-level message: versioned, with its own encode and decode.

    `TYPE_CODE` 0: a msgpack map {"v", "type": class name, field: value}. Nonzero: a msgpack
    array [v, TYPE_CODE, value, ...] in field order (trailing absent optional fields left out,
    an absent one in between nil), with floats packed as float32.
    """

    TYPE_CODE: ClassVar[int] = 0

    def encode(self) -> bytes:
        if self.TYPE_CODE:
            wire = self._to_wire()
            values = [wire.get(name) for name in self.field_names()]
            while values and values[-1] is None:
                values.pop()
            return msgpack.packb([SCHEMA_VERSION, self.TYPE_CODE, *values], use_bin_type=True, use_single_float=True)
        wire = {"v": SCHEMA_VERSION, "type": type(self).__name__, **self._to_wire()}
        return msgpack.packb(wire, use_bin_type=True)

    @classmethod
    def decode(cls, payload: bytes, **options):
        """Decode and validate `payload`; raises SchemaError for anything malformed."""
        where = cls.__name__
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise _fail(where, f"payload must be bytes, got {type(payload).__name__}")
        if len(payload) > MAX_MESSAGE_BYTES:
            raise _fail(where, f"{len(payload)} bytes, more than {MAX_MESSAGE_BYTES}")
        try:
            data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
        except Exception as error:  # msgpack raises several types for malformed input
            raise _fail(where, f"not valid msgpack ({type(error).__name__}: {str(error)[:80]})") from None
        if cls.TYPE_CODE:
            fast = cls._decode_fast(data, **options)
            if fast is not None:
                return fast
            data = cls._named(data, where)
        elif not isinstance(data, dict):
            raise _fail(where, f"expected a map, got {type(data).__name__}")
        version = data.pop("v", None)
        if version != SCHEMA_VERSION:
            raise _fail(where, f"schema version {version!r}, this adamap reads {SCHEMA_VERSION}")
        kind = data.pop("type", None)
        if kind != cls.__name__:
            raise _fail(where, f"message type {str(kind)[:40]!r}, expected {cls.__name__!r}")
        return cls._from_wire(data, where, **options)

    @classmethod
    def _decode_fast(cls, data, **options):
        """The decoded message when the unpacked positional `data` is well formed in the common
        way, else None, and the full validation decides (and says what is wrong). Whatever it
        accepts, the full validation accepts with the same values (tested on the fuzz corpus)."""
        return None

    @classmethod
    def _named(cls, data, where: str) -> dict:
        """A positional message's values by field name ("v", "type" the class name when the code is
        right); absent (nil) fields left out, so that `_from_wire` says which one is missing."""
        if not isinstance(data, list):
            raise _fail(where, f"expected an array, got {type(data).__name__}")
        names = cls.field_names()
        if len(data) < 2 or len(data) > 2 + len(names):
            raise _fail(where, f"{len(data)} values, expected 2 to {2 + len(names)} ([v, type code, {len(names)} fields])")
        code = data[1]
        named = {"v": data[0], "type": cls.__name__ if code == cls.TYPE_CODE and type(code) is int else code}
        named.update((name, value) for name, value in zip(names, data[2:]) if value is not None)
        return named


def _compact_number(value):
    """An integral number as an int (one byte for a count or a flag), any other as it is."""
    number = float(value)
    return int(number) if number.is_integer() and abs(number) < 2**31 else value


def wire_fields(cls: type[Envelope], payload: bytes) -> dict:
    """A message's wire form by field name ({"v", "type", field: wire value}), whatever its layout:
    for tests and tools that look at or alter what travels (`pack_fields` packs it back)."""
    data = msgpack.unpackb(payload, raw=False)
    return cls._named(data, cls.__name__) if cls.TYPE_CODE else data


def pack_fields(cls: type[Envelope], wire: dict) -> bytes:
    """Pack a wire form by field name as `cls` lays it out (a positional message: "type" the class
    name becomes its code, names it does not know go after its fields), valid or not."""
    if not cls.TYPE_CODE:
        return msgpack.packb(wire, use_bin_type=True)
    kind = wire.get("type")
    names = cls.field_names()
    values = [wire.get("v"), cls.TYPE_CODE if kind == cls.__name__ else kind, *(wire.get(name) for name in names),
              *(value for name, value in wire.items() if name not in names and name not in ("v", "type"))]
    while len(values) > 2 and values[-1] is None:
        values.pop()
    return msgpack.packb(values, use_bin_type=True, use_single_float=True)


def _vec(n: int, *, lo: float = -1e7, hi: float = 1e7) -> Arr:
    return Arr((n,), ("float32", "float64"), lo, hi)


# ---------------------------------------------------------------------------------------------
# Uplink


@dataclass
class ObjectDescriptor(Message):
    """One detected object as a vehicle sends it (world frame, metres, radians, m/s).

    The trajectory model is the Kalman state [X, Y, dX, dY] = (`center_m`[:2],
    `velocity_mps`[:2]) with `kalman_covariance` (4, 4). `shape` holds the encoded cloud per
    `shape_codec` (b"" with "none", e.g. when the edge already has a good shape, AdaMap-Reuse);
    `rf` is the representation factor (0 when not a VAE latent); `num_points` the raw points.

    On the wire a descriptor is a compact msgpack array: the centre in float32, the other
    numbers in one float16 block (yaw, size, velocity, probabilities, the covariance's upper
    triangle), small integers, the shape bytes, and the stamp as an offset before the report's.
    With an RF 64 float16 latent it takes under 100 bytes.
    """

    track_id: int
    center_m: np.ndarray
    yaw_rad: float
    size_m: np.ndarray
    label: str
    label_probability: float
    existence_probability: float
    velocity_mps: np.ndarray
    kalman_covariance: np.ndarray
    shape_codec: str
    rf: int
    shape: bytes
    num_points: int
    stamp_ns: int

    @property
    def kalman_state(self) -> np.ndarray:
        """(4,) [X, Y, dX, dY]."""
        return np.array([*self.center_m[:2], *self.velocity_mps[:2]], dtype=np.float64)

    def _wire_array(self, report_stamp_ns: int) -> list:
        cov = np.asarray(self.kalman_covariance, dtype=np.float64)
        small = np.concatenate(
            [
                [self.yaw_rad],
                np.asarray(self.size_m, np.float64),
                np.asarray(self.velocity_mps, np.float64),
                [self.label_probability, self.existence_probability],
                cov[_TRIU],
            ]
        ).astype("<f2")
        return [
            int(self.track_id),
            np.asarray(self.center_m, "<f4").tobytes(),
            small.tobytes(),
            LABELS.index(self.label),
            SHAPE_CODECS.index(self.shape_codec),
            int(self.rf),
            bytes(self.shape),
            int(self.num_points),
            int(report_stamp_ns) - int(self.stamp_ns),
        ]


_INT_COLUMNS = ((0, "track_id"), (3, "label"), (4, "shape_codec"), (5, "rf"), (7, "num_points"), (8, "stamp_ns"))


@dataclass
class DescriptorColumns:
    """K object descriptors as columns, as the edge reads them (no object per descriptor).

    `track_id`, `label` (index into LABELS), `codec` (index into SHAPE_CODECS), `rf`,
    `num_points`, `stamp_ns` (K,) int64; `center_m` (K, 3) float64; `attributes` (K, 19) float64
    [yaw, size (3), velocity (3), label probability, existence probability, the covariance's
    upper triangle (10)]; `shapes` the K shape byte strings. `vehicle_id` (K,) the reporting CAV
    (set by `concat`, -1 within one report).
    """

    track_id: np.ndarray
    center_m: np.ndarray
    attributes: np.ndarray
    label: np.ndarray
    codec: np.ndarray
    rf: np.ndarray
    num_points: np.ndarray
    stamp_ns: np.ndarray
    shapes: list
    vehicle_id: np.ndarray

    def __len__(self) -> int:
        return len(self.track_id)

    @property
    def yaw_rad(self) -> np.ndarray:
        return self.attributes[:, 0]

    @property
    def size_m(self) -> np.ndarray:
        return self.attributes[:, 1:4]

    @property
    def velocity_mps(self) -> np.ndarray:
        return self.attributes[:, 4:7]

    @property
    def label_probability(self) -> np.ndarray:
        return self.attributes[:, 7]

    @property
    def existence_probability(self) -> np.ndarray:
        return self.attributes[:, 8]

    @property
    def has_shape(self) -> np.ndarray:
        """(K,) whether a descriptor carries shape bytes."""
        return (self.codec != 0) & np.fromiter(map(len, self.shapes), np.int64, len(self.shapes)).astype(bool)

    def covariance(self) -> np.ndarray:
        """(K, 4, 4) symmetric Kalman covariances."""
        cov = np.zeros((len(self), 4, 4))
        cov[:, _TRIU[0], _TRIU[1]] = self.attributes[:, 9:19]
        return cov + np.triu(cov, 1).transpose(0, 2, 1)

    def descriptors(self) -> list[ObjectDescriptor]:
        """One `ObjectDescriptor` per row."""
        attributes, covariance = self.attributes, self.covariance()
        return [
            ObjectDescriptor(
                track_id=track_id, center_m=self.center_m[k], yaw_rad=float(attributes[k, 0]), size_m=attributes[k, 1:4].copy(),
                label=LABELS[label], label_probability=float(attributes[k, 7]), existence_probability=float(attributes[k, 8]),
                velocity_mps=attributes[k, 4:7].copy(), kalman_covariance=covariance[k], shape_codec=SHAPE_CODECS[codec],
                rf=rf, shape=self.shapes[k], num_points=num_points, stamp_ns=stamp_ns,
            )
            for k, (track_id, label, codec, rf, num_points, stamp_ns) in enumerate(zip(
                self.track_id.tolist(), self.label.tolist(), self.codec.tolist(), self.rf.tolist(),
                self.num_points.tolist(), self.stamp_ns.tolist()))
        ]

    @classmethod
    def from_descriptors(cls, descriptors: list[ObjectDescriptor], vehicle_ids=None) -> DescriptorColumns:
        """Columns of `descriptors` (e.g. ones built in memory); `vehicle_ids` one per descriptor."""
        count = len(descriptors)
        cov = np.array([np.asarray(d.kalman_covariance, np.float64) for d in descriptors]).reshape(count, 4, 4)
        attributes = np.zeros((count, 19))
        for k, d in enumerate(descriptors):
            attributes[k, 0] = d.yaw_rad
            attributes[k, 1:4] = d.size_m
            attributes[k, 4:7] = d.velocity_mps
            attributes[k, 7:9] = d.label_probability, d.existence_probability
        attributes[:, 9:19] = cov[:, _TRIU[0], _TRIU[1]]

        def ints(values):
            return np.fromiter(values, np.int64, count)

        return cls(
            track_id=ints(d.track_id for d in descriptors),
            center_m=np.array([np.asarray(d.center_m, np.float64) for d in descriptors]).reshape(count, 3),
            attributes=attributes, label=ints(LABELS.index(d.label) for d in descriptors),
            codec=ints(SHAPE_CODECS.index(d.shape_codec) for d in descriptors), rf=ints(d.rf for d in descriptors),
            num_points=ints(d.num_points for d in descriptors), stamp_ns=ints(d.stamp_ns for d in descriptors),
            shapes=[bytes(d.shape) for d in descriptors],
            vehicle_id=np.full(count, -1, np.int64) if vehicle_ids is None else np.asarray(vehicle_ids, np.int64),
        )

    @classmethod
    def concat(cls, parts: list[DescriptorColumns], vehicle_ids: list[int]) -> DescriptorColumns:
        """The rows of several reports' columns, each part's rows tagged with its CAV's id."""
        if not parts:
            return cls.empty()
        counts = [len(part) for part in parts]

        def join(name):
            return np.concatenate([getattr(part, name) for part in parts])

        return cls(
            track_id=join("track_id"), center_m=join("center_m"), attributes=join("attributes"), label=join("label"),
            codec=join("codec"), rf=join("rf"), num_points=join("num_points"), stamp_ns=join("stamp_ns"),
            shapes=[shape for part in parts for shape in part.shapes],
            vehicle_id=np.repeat(np.asarray(vehicle_ids, np.int64), counts),
        )

    @classmethod
    def empty(cls) -> DescriptorColumns:
        ints = np.zeros(0, np.int64)
        return cls(ints, np.zeros((0, 3)), np.zeros((0, 19)), ints, ints, ints, ints, ints, [], ints)

    @classmethod
    def from_wire(cls, items, where: str, report_stamp_ns: int) -> DescriptorColumns:
        """Decode and validate a report's descriptor arrays, the numeric blocks of all at once."""
        if not isinstance(items, list) or len(items) > MAX_OBJECTS:
            raise _fail(where, f"expected a list of at most {MAX_OBJECTS} objects")
        if not items:
            return cls.empty()
        for i, data in enumerate(items):
            if type(data) is not list or len(data) != 9:
                raise _fail(f"{where}[{i}]", "expected a 9-item descriptor array")
        columns = list(zip(*items))
        centers_raw, small_raw, shapes = columns[1], columns[2], list(columns[6])
        if not (set(map(type, centers_raw)) == {bytes} == set(map(type, small_raw)) and set(map(len, centers_raw)) == {12}
                and set(map(len, small_raw)) == {38} and set(map(type, shapes)) == {bytes}
                and max(map(len, shapes)) <= 4 * 1024 * 1024):
            for i, (center, small, shape) in enumerate(zip(centers_raw, small_raw, shapes)):
                if type(center) is not bytes or len(center) != 12:
                    raise _fail(f"{where}[{i}].center_m", "expected 3 float32 values as bytes")
                if type(small) is not bytes or len(small) != 38:
                    raise _fail(f"{where}[{i}].attributes", "expected 19 float16 values as bytes")
                if type(shape) is not bytes or len(shape) > 4 * 1024 * 1024:
                    raise _fail(f"{where}[{i}].shape", "expected at most 4 MiB of bytes")
        int_columns = [columns[column] for column, _ in _INT_COLUMNS]
        bounds = [*_INT_HI.tolist()[:-1], report_stamp_ns]
        if all(type(value) is int and 0 <= value <= hi for values, hi in zip(int_columns, bounds) for value in values):
            table = np.array(int_columns, np.int64)  # a few dozen numbers: checked in Python, cheaper than numpy's reductions
        else:
            for (column, name), values, hi in zip(_INT_COLUMNS, int_columns, bounds):
                for i, value in enumerate(values):
                    if type(value) is not int:
                        raise _fail(f"{where}[{i}].{name}", f"expected an integer, got {type(value).__name__}")
                    if not 0 <= value <= hi:
                        raise _fail(f"{where}[{i}].{name}", f"{value!r} out of range [0, {hi}]")
        ints = dict(zip((name for _, name in _INT_COLUMNS), table))
        centers = np.frombuffer(b"".join(centers_raw), "<f4").reshape(-1, 3).astype(np.float64)
        small = np.frombuffer(b"".join(small_raw), "<f2").reshape(-1, 19).astype(np.float64)
        if not ((np.abs(centers) <= 1e5).all() and ((small >= _SMALL_LO) & (small <= _SMALL_HI)).all()):  # NaN fails
            _check_rows(centers, lambda rows: (np.abs(rows) <= 1e5).all(axis=1), where, "center_m", "out of range [-1e5, 1e5] m")
            _check_rows(small, lambda rows: np.isfinite(rows).all(axis=1), where, "attributes", "holds NaN or infinity")
            for name, columns_, ok, what in _ATTRIBUTE_BOUNDS:
                _check_rows(small[:, columns_], ok, where, name, what)
        return cls(
            track_id=ints["track_id"], center_m=centers, attributes=small, label=ints["label"],
            codec=ints["shape_codec"], rf=ints["rf"], num_points=ints["num_points"],
            stamp_ns=report_stamp_ns - ints["stamp_ns"], shapes=shapes, vehicle_id=np.full(len(items), -1, np.int64),
        )


_INT_HI = np.array([2**62, len(LABELS) - 1, len(SHAPE_CODECS) - 1, 1024, 10_000_000, 0], np.int64)
"""Upper bounds of the integer columns of `_INT_COLUMNS` (the last, the stamp offset, is the report's stamp)."""


_ATTRIBUTE_BOUNDS = (
    ("yaw_rad", slice(0, 1), lambda rows: (np.abs(rows) <= 10).all(axis=1), "out of range [-10, 10]"),
    ("size_m", slice(1, 4), lambda rows: ((rows >= 0) & (rows <= 50)).all(axis=1), "box size out of range [0, 50] m"),
    ("velocity_mps", slice(4, 7), lambda rows: (np.abs(rows) <= 200).all(axis=1), "speed out of range [-200, 200] m/s"),
    ("existence_probability", slice(7, 9), lambda rows: ((rows >= 0) & (rows <= 1)).all(axis=1), "probability out of range [0, 1]"),
)
_LOWER = np.array([-10, 0, 0, 0, -200, -200, -200, 0, 0])
_UPPER = np.array([10, 50, 50, 50, 200, 200, 200, 1, 1])


_FLOAT16_MAX = 65504.0
_SMALL_LO = np.concatenate([_LOWER, np.full(10, -_FLOAT16_MAX)])
_SMALL_HI = np.concatenate([_UPPER, np.full(10, _FLOAT16_MAX)])
"""Bounds of a descriptor's 19 float16 attributes (finite covariance entries: float16 overflows to inf)."""


def _check_rows(values: np.ndarray, ok, where: str, name: str, what: str) -> None:
    good = ok(values)
    if not good.all():
        raise _fail(f"{where}[{int(np.flatnonzero(~good)[0])}].{name}", what)


_TRIU = np.triu_indices(4)


class Descriptors:
    """Field spec of a report's object list: compact descriptor arrays, stamped from the report."""


class RowShapes:
    """Field spec of a report's `row_shapes`: a list of at most MAX_OBJECTS 5-item arrays
    (`unpack_row_shapes` reads them against the report's keep-alive rows)."""


def _row_shape_arrays(value) -> bool:
    return type(value) is list and len(value) <= MAX_OBJECTS and all(type(item) is list and len(item) == 5 for item in value)


def pack_row_shapes(row_indices, codecs, rfs, num_points, shapes) -> list | None:
    """A report's `row_shapes`: per shape, [index of its keep-alive row, codec (an index of
    SHAPE_CODECS), RF, the object's raw points, shape bytes]; None when there are none."""
    entries = [[int(index), SHAPE_CODECS.index(codec), int(rf), int(points), bytes(shape)]
               for index, codec, rf, points, shape in zip(row_indices, codecs, rfs, num_points, shapes)]
    return entries or None


def unpack_row_shapes(value, *, rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    """(row index, codec, RF, raw points, each (K,) int64; shape bytes (K,)) of a report's
    `row_shapes` with `rows` keep-alive rows; SchemaError if malformed (an index out of its rows
    or given twice, a codec, RF or count out of range, a shape that is not at most 4 MiB of bytes)."""
    where = "VehicleReport.row_shapes"
    if value is None:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty, empty, []
    if not _row_shape_arrays(value):
        raise _fail(where, f"expected a list of at most {MAX_OBJECTS} 5-item arrays")
    bounds = ((0, rows - 1, "row index"), (1, len(SHAPE_CODECS) - 1, "codec"), (0, 1024, "rf"), (0, 10_000_000, "num_points"))
    for i, item in enumerate(value):
        for (lo, hi, name), number in zip(bounds, item[:4]):
            if type(number) is not int or not lo <= number <= hi:
                raise _fail(f"{where}[{i}].{name}", f"{number!r} is not an integer in [{lo}, {hi}]")
        if type(item[4]) is not bytes or len(item[4]) > 4 * 1024 * 1024:
            raise _fail(f"{where}[{i}].shape", "expected at most 4 MiB of bytes")
    indices = np.array([item[0] for item in value], np.int64)
    if len(np.unique(indices)) != len(indices):
        raise _fail(where, "a keep-alive row with two shapes")
    columns = np.array([item[:4] for item in value], np.int64).reshape(-1, 4)
    return columns[:, 0], columns[:, 1], columns[:, 2], columns[:, 3], [item[4] for item in value]


KEEP_ALIVE_DTYPE = np.dtype([("object_id", "<u2"), ("offset_cm", "<i2", (2,)), ("yaw_rad", "<f2"),
                             ("velocity_mps", "<f2", (2,)), ("position_std", "u1"), ("velocity_std", "u1")])
KEEP_ALIVE_BYTES = KEEP_ALIVE_DTYPE.itemsize
"""A keep-alive row: the low 16 bits of a map object's id (`ROW_ID_MODULUS`: the edge takes the
object with those bits nearest the row's centre, `ObjectTable.resolve`), the CAV's XY centre as
a centimetre offset from the report's ego position (int16: within 327 m of the CAV), yaw and XY
velocity (float16), and the standard deviations of its position and velocity in steps of
`KEEP_ALIVE_STD_STEPS` (uint8): 14 bytes, where a descriptor takes 65."""

ROW_ID_MODULUS = 2**16
"""A keep-alive row names its map object by its id modulo this: the ids of the objects a map
holds at once near one CAV lie far less than this apart."""

KEEP_ALIVE_REACH_M = 327.0
"""How far from the ego position (along x and along y) a keep-alive row's centre can lie."""

KEEP_ALIVE_STD_STEPS = (0.02, 0.04)
"""Steps of a row's position (m) and velocity (m/s) deviations: at least one step, at most 255."""

ROW_DTYPE = np.dtype([("object_id", "<i8"), ("center_m", "<f8", (2,)), ("yaw_rad", "<f8"), ("velocity_mps", "<f8", (2,)),
                      ("position_std_m", "<f8"), ("velocity_std_mps", "<f8")])
"""Keep-alive rows as `unpack_keep_alives` returns them: world centres and deviations in metres
(`object_id` the low bits that travel)."""


def pack_keep_alives(object_ids, centers_m, yaws_rad, velocities_mps, covariances, *, origin_m) -> bytes:
    """A report's `keep_alive` bytes: per object its map id, centre (K, >= 2) in the world frame,
    yaw (K,), velocity (K, >= 2) and Kalman covariance (K, 4, 4) of [X, Y, dX, dY], its diagonal
    kept as two deviations; `origin_m` (>= 2) the report's ego position as its receivers know it
    (its own ego_pose, or the dead-reckoned one). ValueError for a centre 327 m or more from it."""
    count = len(object_ids)
    rows = np.zeros(count, KEEP_ALIVE_DTYPE)
    if count:
        covariances = np.asarray(covariances, np.float64).reshape(count, 4, 4)
        diagonal = np.clip(np.diagonal(covariances, axis1=1, axis2=2), 0.0, None)
        offsets = np.round((np.asarray(centers_m, np.float64).reshape(count, -1)[:, :2]
                            - np.asarray(origin_m, np.float64)[:2]) * 100.0)
        if not np.all(np.abs(offsets) <= 32767):  # NaN fails too
            raise ValueError(f"a keep-alive centre is not within {KEEP_ALIVE_REACH_M:g} m of the ego position")
        position_step, velocity_step = KEEP_ALIVE_STD_STEPS
        rows["object_id"] = np.asarray(object_ids, np.int64) % ROW_ID_MODULUS
        rows["offset_cm"] = offsets
        rows["yaw_rad"] = np.asarray(yaws_rad, np.float64).reshape(count)
        rows["velocity_mps"] = np.asarray(velocities_mps, np.float64).reshape(count, -1)[:, :2]
        rows["position_std"] = np.clip(np.round(np.sqrt(diagonal[:, :2].mean(axis=1)) / position_step), 1, 255)
        rows["velocity_std"] = np.clip(np.round(np.sqrt(diagonal[:, 2:].mean(axis=1)) / velocity_step), 1, 255)
    return rows.tobytes()


def unpack_keep_alives(payload: bytes, *, origin_m) -> np.ndarray:
    """The rows (`ROW_DTYPE`) of a report's `keep_alive` bytes, validated, centred on `origin_m`
    (the report's ego position); SchemaError if malformed."""
    where = "VehicleReport.keep_alive"
    if len(payload) % KEEP_ALIVE_BYTES or len(payload) > MAX_OBJECTS * KEEP_ALIVE_BYTES:
        raise _fail(where, f"{len(payload)} bytes: expected at most {MAX_OBJECTS} rows of {KEEP_ALIVE_BYTES}")
    wire = np.frombuffer(payload, KEEP_ALIVE_DTYPE)
    checks = (
        ("yaw_rad", np.abs(wire["yaw_rad"]) <= 10, "out of range [-10, 10]"),
        ("velocity_mps", np.abs(wire["velocity_mps"]) <= 200, "speed out of range [-200, 200] m/s"),
        ("position_std", wire["position_std"] >= 1, "zero: at least one step"),
        ("velocity_std", wire["velocity_std"] >= 1, "zero: at least one step"),
    )
    for name, ok, what in checks:  # NaN fails every comparison
        ok = ok.reshape(len(wire), -1).all(axis=1)
        if not ok.all():
            raise _fail(f"{where}[{int(np.flatnonzero(~ok)[0])}].{name}", what)
    rows = np.zeros(len(wire), ROW_DTYPE)
    position_step, velocity_step = KEEP_ALIVE_STD_STEPS
    rows["object_id"] = wire["object_id"]
    rows["center_m"] = wire["offset_cm"] / 100.0 + np.asarray(origin_m, np.float64)[:2]
    outside = np.flatnonzero(~(np.abs(rows["center_m"]) <= 1e5).all(axis=1))
    if len(outside):
        raise _fail(f"{where}[{int(outside[0])}].offset_cm", "centre out of range [-1e5, 1e5] m")
    rows["yaw_rad"], rows["velocity_mps"] = wire["yaw_rad"], wire["velocity_mps"]
    rows["position_std_m"], rows["velocity_std_mps"] = wire["position_std"] * position_step, wire["velocity_std"] * velocity_step
    return rows


MAX_SEEN_ID = 2**32 - 1
"""The largest map object id a report's `seen` list can name (ids count the map's objects from 0)."""


def pack_seen(object_ids) -> list | None:
    """A report's `seen` list: the map object ids, ascending, the first as it is and each next as
    its difference from the one before (msgpack packs an integer below 128 in one byte, where the
    ids themselves soon need three); None when there are none. ValueError for a repeated id or one
    out of [0, MAX_SEEN_ID]."""
    ids = np.sort(np.asarray(object_ids, np.int64).reshape(-1))
    if not len(ids):
        return None
    if ids[0] < 0 or ids[-1] > MAX_SEEN_ID or np.any(np.diff(ids) == 0):
        raise ValueError(f"seen ids must be distinct and within [0, {MAX_SEEN_ID}]")
    return [int(ids[0]), *np.diff(ids).tolist()]


def unpack_seen(seen) -> np.ndarray:
    """The map object ids (K,) int64 a report's `seen` list names (`pack_seen`); SchemaError if
    malformed: a difference that is not positive, or an id beyond MAX_SEEN_ID."""
    where = "VehicleReport.seen"
    if seen is None:
        return np.zeros(0, np.int64)
    steps = np.asarray(seen, np.int64)
    bad = np.flatnonzero(steps[1:] < 1)
    if len(bad):
        raise _fail(f"{where}[{int(bad[0]) + 1}]", "expected a positive difference from the id before")
    ids = np.cumsum(steps)
    if len(ids) and ids[-1] > MAX_SEEN_ID:
        raise _fail(where, f"ids beyond {MAX_SEEN_ID}")
    return ids


@dataclass
class VehicleReport(Envelope):
    """What a CAV sends each frame on `adamap/vehicle/{vehicle_id}/descriptors`.

    `ego_pose` (6,) is [x, y, z, roll, pitch, yaw] of the LiDAR in the world frame and
    `ego_velocity_mps` (3,) its velocity; both absent (nil) when the vehicle's state is where the
    receivers dead-reckon it from the last report of this vehicle that carried them
    (`reckon_ego`; `EgoStates` keeps that reference), as ETSI CPM generation rules leave out what
    a receiver predicts: 38 bytes less a report;
    `timings_ms` holds each measured compute stage (e.g. localize_ms, select_ms, optimise_ms,
    encode_ms, compute_ms = their sum) and `compute_clock` says how they were measured.
    `area_points` (absent for most systems) holds scan points outside the objects in the LiDAR
    frame (`ego_pose` places them), zstd-compressed float32 (N, 3): Where2comm's blind-spot areas.
    `keep_alive` (absent for most systems) updates map objects whose shape the map holds:
    `KEEP_ALIVE_BYTES` a row (`pack_keep_alives`), the map object's id and the CAV's measurement
    of it, where a descriptor would repeat the size, label and shape the map already has
    (AdaMap-Reuse); the edge fills in the rest from the map. `seen` (absent for most systems)
    names the map objects the CAV sees where the map predicts them (`pack_seen`: about a byte an
    object, where a keep-alive row takes 14): the edge marks each seen at the report's stamp,
    without a measurement (`GlobalMap.mark_seen`), which keeps the object confirmed (AdaMap-Reuse,
    for an object the map saw too long ago). `row_shapes` (absent for most systems) gives shapes
    to some keep-alive rows (`pack_row_shapes`: the row's index, codec, RF, raw points and shape
    bytes): a shape of an object the map holds goes with its row, where a descriptor would repeat
    the box the map already has (AdaMap-Reuse).

    It travels positionally (`TYPE_CODE`), its policy, compute clock and timing names by code
    (`POLICY_CODES`, `TIMING_CODES`): a report without objects, timed by its compute time alone
    in whole milliseconds, is 61 bytes (23 when it leaves its ego state to dead reckoning; 4 less
    while its stamp is below 2^32 ns), where a map
    with field names, array maps and float64 numbers took about 350 (wire version 1) and the
    positional array with names as strings 130 (version 2).
    """

    TYPE_CODE: ClassVar[int] = 1

    vehicle_id: int
    frame: int
    stamp_ns: int
    ego_pose: np.ndarray | None
    ego_velocity_mps: np.ndarray | None
    timings_ms: dict
    compute_clock: str
    policy: str
    objects: list
    cell_id: int = 0
    area_points: bytes | None = None
    keep_alive: bytes | None = None
    seen: list | None = None
    row_shapes: list | None = None

    SPEC: ClassVar = {
        "vehicle_id": Num(0, MAX_VEHICLE_ID, integer=True),
        "frame": Num(0, 2**31, integer=True),
        "stamp_ns": Num(0, MAX_STAMP_NS, integer=True),
        "ego_pose": Packed(6, lo=-1e5, hi=1e5),
        "ego_velocity_mps": Packed(3, lo=-200.0, hi=200.0),
        "timings_ms": NumMap(0.0, 1e7, codes=TIMING_CODES),
        "compute_clock": Text(COMPUTE_CLOCKS, codes=COMPUTE_CLOCKS),
        "policy": Text(max_len=32, codes=POLICY_CODES),
        "objects": Descriptors(),
        "cell_id": Num(0, 65535, integer=True),
        "area_points": Blob(),
        "keep_alive": Blob(max_len=MAX_OBJECTS * KEEP_ALIVE_BYTES),
        "seen": IntList(0, MAX_SEEN_ID, MAX_OBJECTS),
        "row_shapes": RowShapes(),
    }
    OPTIONAL: ClassVar = frozenset({"ego_pose", "ego_velocity_mps", "area_points", "keep_alive", "seen", "row_shapes"})

    @property
    def reckoned(self) -> bool:
        """Whether the report leaves its ego pose and velocity to the receivers' dead reckoning."""
        return self.ego_pose is None

    def _to_wire(self) -> dict:
        wire = super()._to_wire()
        wire["objects"] = [obj._wire_array(self.stamp_ns) for obj in self.objects]
        return wire

    @classmethod
    def _decode_fast(cls, data, *, header_only: bool = False, columns: bool = False):
        """The header checked field by field without the generic dispatch (the edge decodes every
        report); None for anything unusual (a missing or odd value), which `_from_wire` judges."""
        if type(data) is not list or not 12 <= len(data) <= 16 or data[0] != SCHEMA_VERSION or data[1] != cls.TYPE_CODE \
                or type(data[1]) is not int:
            return None
        vehicle_id, frame, stamp_ns, pose, velocity, timings, clock, policy, objects, cell_id = data[2:12]
        area_points = data[12] if len(data) >= 13 else None
        keep_alive = data[13] if len(data) >= 14 else None
        seen = data[14] if len(data) >= 15 else None
        row_shapes = data[15] if len(data) == 16 else None
        spec = cls.SPEC
        integers = ((vehicle_id, spec["vehicle_id"]), (frame, spec["frame"]), (stamp_ns, spec["stamp_ns"]), (cell_id, spec["cell_id"]))
        if not (all(type(value) is int and kind.lo <= value <= kind.hi for value, kind in integers)
                and type(objects) is list
                and (area_points is None or (type(area_points) is bytes and len(area_points) <= spec["area_points"].max_len))
                and (keep_alive is None or (type(keep_alive) is bytes and len(keep_alive) <= spec["keep_alive"].max_len))
                and (seen is None or (type(seen) is list and len(seen) <= MAX_OBJECTS
                                      and all(type(step) is int and 0 <= step <= MAX_SEEN_ID for step in seen)))
                and (row_shapes is None or _row_shape_arrays(row_shapes))):
            return None
        if (pose is None) != (velocity is None):
            return None
        try:
            clock = _check_text(spec["compute_clock"], clock, "")
            policy = _check_text(spec["policy"], policy, "")
            values = dict(vehicle_id=vehicle_id, frame=frame, stamp_ns=stamp_ns,
                          ego_pose=None if pose is None else _check_packed(spec["ego_pose"], pose, ""),
                          ego_velocity_mps=None if velocity is None else _check_packed(spec["ego_velocity_mps"], velocity, ""),
                          timings_ms=_check_coded_map(spec["timings_ms"], timings, ""), compute_clock=clock, policy=policy,
                          objects=[], cell_id=cell_id, area_points=area_points, keep_alive=keep_alive, seen=seen,
                          row_shapes=row_shapes)
            if header_only:
                return cls(**values) if _descriptor_arrays(objects) else None
            table = DescriptorColumns.from_wire(objects, f"{cls.__name__}.objects", stamp_ns)
        except SchemaError:
            return None
        report = cls(**values)
        if columns:
            return report, table
        report.objects = table.descriptors()
        return report

    @classmethod
    def decode_header(cls, payload: bytes) -> VehicleReport:
        """Decode and validate every field but the descriptors' contents (objects comes back empty).

        For relays such as the channel emulator, which route a report by its header and forward
        its bytes untouched; the receiver decodes it in full. The object list must still be a list
        of at most MAX_OBJECTS descriptor arrays.
        """
        return cls.decode(payload, header_only=True)

    @classmethod
    def decode_columns(cls, payload: bytes) -> tuple[VehicleReport, DescriptorColumns]:
        """Decode and validate a report, its descriptors as `DescriptorColumns` (objects stays empty).

        What the edge reads: the same validation as `decode`, without an object per descriptor.
        """
        return cls.decode(payload, columns=True)

    @classmethod
    def _from_wire(cls, data, where: str, *, header_only: bool = False, columns: bool = False):
        if isinstance(data, dict) and ("ego_pose" in data) != ("ego_velocity_mps" in data):
            raise _fail(where, "ego_pose and ego_velocity_mps travel together or not at all (dead-reckoned)")
        if isinstance(data, dict) and "objects" in data:
            objects = data.pop("objects")
            report = super()._from_wire({**data, "objects": []}, where)
            if header_only:
                if not _descriptor_arrays(objects):
                    raise _fail(f"{where}.objects", f"expected a list of at most {MAX_OBJECTS} descriptor arrays")
                return report
            table = DescriptorColumns.from_wire(objects, f"{where}.objects", report.stamp_ns)
            if columns:
                return report, table
            report.objects = table.descriptors()
            return report
        if columns:
            raise _fail(where, "missing field 'objects'")
        return super()._from_wire(data, where)


def reckon_ego(pose, velocity, dt_s: float) -> tuple[float, ...]:
    """The ego pose (6,) a report without one stands for: the reference `pose` moved by its
    `velocity` (x, y, z) for `dt_s` seconds, its angles unchanged."""
    x, y, z, roll, pitch, yaw = (float(v) for v in pose)
    vx, vy, vz = (float(v) for v in velocity)
    return (x + vx * dt_s, y + vy * dt_s, z + vz * dt_s, roll, pitch, yaw)


class EgoStates:
    """What a receiver of reports (the edge, the channel emulator) knows of each vehicle's ego
    state: the last poses and velocities it sent (`keep` of them, by stamp, so that reports
    decoded out of order each find theirs), to dead-reckon the reports that leave them out, for
    at most `max_age_s` (a vehicle sends its own at least every `[fleet] ego_refresh_s`)."""

    def __init__(self, *, keep: int = 4, max_age_s: float = 4.0):
        self.keep, self.max_age_s = keep, max_age_s
        self._sent: dict[int, list[tuple[int, tuple[float, ...], tuple[float, ...]]]] = {}

    def resolve(self, vehicle_id: int, stamp_ns: int, pose, velocity) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The report's ego (pose (6,), velocity (3,)) as tuples: its own, which the vehicle's
        later reports reckon from, or that of its latest earlier report that carried one,
        dead-reckoned to `stamp_ns`. SchemaError for a report without them that has no such
        reference (none, or older than `max_age_s`), or whose reckoned pose leaves the pose's bounds."""
        sent = self._sent.setdefault(vehicle_id, [])
        if pose is not None:
            ego = (tuple(float(v) for v in pose), tuple(float(v) for v in velocity))
            stamps = [s for s, _, _ in sent]
            if stamp_ns not in stamps:
                sent.insert(sum(s < stamp_ns for s in stamps), (stamp_ns, *ego))
                del sent[:-self.keep]
            return ego
        earlier = [entry for entry in sent if entry[0] <= stamp_ns]
        if not earlier:
            raise SchemaError(f"VehicleReport.ego_pose: vehicle {vehicle_id} left its pose to dead reckoning, and this "
                              "receiver has no earlier pose of it")
        reference_ns, reference, reference_velocity = earlier[-1]
        dt_s = (stamp_ns - reference_ns) * 1e-9
        if dt_s > self.max_age_s:
            raise SchemaError(f"VehicleReport.ego_pose: vehicle {vehicle_id} left its pose to dead reckoning from one "
                              f"{dt_s:.1f} s old (at most {self.max_age_s:g} s)")
        reckoned = reckon_ego(reference, reference_velocity, dt_s)
        bound = VehicleReport.SPEC["ego_pose"]
        if not all(bound.lo <= v <= bound.hi for v in reckoned):
            raise SchemaError(f"VehicleReport.ego_pose: vehicle {vehicle_id}'s dead-reckoned pose leaves [{bound.lo}, {bound.hi}]")
        return reckoned, reference_velocity


def _descriptor_arrays(objects) -> bool:
    """Whether a report's object list has the shape `decode_header` requires (its contents unread)."""
    return isinstance(objects, list) and len(objects) <= MAX_OBJECTS and all(type(item) is list and len(item) == 9 for item in objects)


_DELIVERY_SPEC = {
    "size_bytes": Num(0, MAX_MESSAGE_BYTES, integer=True),
    "delay_ms": Num(0.0, 1e8),
    "delay_parts_ms": NumMap(0.0, 1e8),
    "sinr_db": Num(-300.0, 300.0),
    "rate_bps": Num(0.0, 1e12),
}
"""What the channel emulator attaches to a message it delivers (a report, a map update): its bytes and delay."""


@dataclass
class DeliveredReport(Envelope):
    """A report as the channel emulator forwards it to the edge: the same bytes plus the delay.

    `report` is the vehicle's encoded `VehicleReport`, byte for byte; `delay_ms` the emulated
    uplink delay and `delay_parts_ms` its components (access, queue, transmission, harq,
    backhaul). `lost` reports carry no bytes (the edge learns of the loss).
    """

    vehicle_id: int
    frame: int
    size_bytes: int
    delay_ms: float
    delay_parts_ms: dict
    sinr_db: float
    rate_bps: float
    lost: bool
    report: bytes
    cell_id: int = 0

    SPEC: ClassVar = {
        "vehicle_id": Num(0, MAX_VEHICLE_ID, integer=True),
        "frame": Num(0, 2**31, integer=True),
        **_DELIVERY_SPEC,
        "lost": Flag(),
        "report": Blob(),
        "cell_id": Num(0, 65535, integer=True),
    }


# ---------------------------------------------------------------------------------------------
# Downlink


@dataclass
class MapObject(Message):
    """One object of the global map. In a delta only `object_id` and the changed fields are set.

    `shape_points` (N, 3) float16 is the fused cloud in the box frame (unit half-sizes);
    `viewers` the vehicle ids that reported it in the last frame it was seen.
    """

    object_id: int
    center_m: np.ndarray | None = None
    yaw_rad: float | None = None
    size_m: np.ndarray | None = None
    label: str | None = None
    existence_probability: float | None = None
    velocity_mps: np.ndarray | None = None
    kalman_state: np.ndarray | None = None
    kalman_covariance: np.ndarray | None = None
    state: str | None = None
    last_seen_ns: int | None = None
    viewers: list | None = None
    shape_points: np.ndarray | None = None
    shape_quality: int | None = None
    shape_stamp_ns: int | None = None

    SPEC: ClassVar = {
        "object_id": Num(0, 2**62, integer=True),
        "center_m": _vec(3, lo=-1e5, hi=1e5),
        "yaw_rad": Num(-10.0, 10.0),
        "size_m": _vec(3, lo=0.0, hi=50.0),
        "label": Text(LABELS),
        "existence_probability": Num(0.0, 1.0),
        "velocity_mps": _vec(3, lo=-200.0, hi=200.0),
        "kalman_state": _vec(4, lo=-1e5, hi=1e5),
        "kalman_covariance": Arr((4, 4), ("float32", "float64"), -1e9, 1e9),
        "state": Text(MAP_OBJECT_STATES),
        "last_seen_ns": Num(0, MAX_STAMP_NS, integer=True),
        "viewers": IntList(0, MAX_VEHICLE_ID, 4096),
        "shape_points": Arr((None, 3), ("float16", "float32"), -100.0, 100.0, MAX_POINTS),
        "shape_quality": Num(0, 10_000_000, integer=True),
        "shape_stamp_ns": Num(0, MAX_STAMP_NS, integer=True),
    }
    OPTIONAL: ClassVar = frozenset(SPEC) - {"object_id"}

    def changed_fields(self) -> dict:
        """The fields this (delta) object sets, by name, without `object_id`."""
        return {
            name: getattr(self, name)
            for name in self.field_names()
            if name != "object_id" and getattr(self, name) is not None
        }


@dataclass
class VehicleState(Message):
    """A CAV as the map knows it: its pose and what the edge measured of its last report."""

    vehicle_id: int
    pose: np.ndarray
    frame: int
    transmission_ms: float
    edge_ms: float
    size_bytes: int
    rate_bps: float

    SPEC: ClassVar = {
        "vehicle_id": Num(0, MAX_VEHICLE_ID, integer=True),
        "pose": _vec(6, lo=-1e5, hi=1e5),
        "frame": Num(0, 2**31, integer=True),
        "transmission_ms": Num(0.0, 1e8),
        "edge_ms": Num(0.0, 1e8),
        "size_bytes": Num(0, MAX_MESSAGE_BYTES, integer=True),
        "rate_bps": Num(0.0, 1e12),
    }


@dataclass
class MapUpdate(Envelope):
    """What the edge broadcasts on `adamap/map/updates` after each frame.

    `kind` "delta": `objects` holds only changed attributes of changed objects and `removed`
    the ids that left the map; "snapshot": the full state (every object with every field), sent
    every few frames and on request, so that a late joiner catches up. `vehicles` carries the
    CAVs' last poses and measured delays (the feedback their rate predictors learn from).
    """

    frame: int
    stamp_ns: int
    kind: str
    cell_id: int
    objects: list
    removed: list
    vehicles: list
    edge_ms: float = 0.0

    SPEC: ClassVar = {
        "frame": Num(0, 2**31, integer=True),
        "stamp_ns": Num(0, MAX_STAMP_NS, integer=True),
        "kind": Text(UPDATE_KINDS),
        "cell_id": Num(0, 65535, integer=True),
        "objects": ListOf("MapObject", 8192),
        "removed": IntList(0, 2**62, 65536),
        "vehicles": ListOf("VehicleState", 8192),
        "edge_ms": Num(0.0, 1e8),
    }


@dataclass
class DeliveredMapUpdate(Envelope):
    """A map update as the channel emulator's downlink delivers it to one cell (`[channel] downlink`).

    `update` is the edge's encoded `MapUpdate`, byte for byte. The cell broadcasts it once, at
    what every vehicle it serves can receive: `delay_ms` is when the last of its `vehicles` has
    it, `delay_parts_ms` that vehicle's components, `sinr_db` and `rate_bps` its link. A `lost`
    broadcast (no vehicle received it) carries no bytes. In lock-step, where the emulator forwards
    it at once, `ready_ns` is when the cell's vehicles have it on the clock of the sensing stamps
    (a vehicle applies it from the first frame sensed at or after it); in real time it is 0 (the
    emulator held it until then).
    """

    cell_id: int
    frame: int
    vehicles: int
    size_bytes: int
    delay_ms: float
    delay_parts_ms: dict
    sinr_db: float
    rate_bps: float
    lost: bool
    update: bytes
    ready_ns: int = 0

    SPEC: ClassVar = {
        "cell_id": Num(0, 65535, integer=True),
        "frame": Num(0, 2**31, integer=True),
        "vehicles": Num(0, 65535, integer=True),
        **_DELIVERY_SPEC,
        "lost": Flag(),
        "update": Blob(),
        "ready_ns": Num(0, MAX_STAMP_NS, integer=True),
    }


@dataclass
class Tick(Envelope):
    """A lock-step frame tick on `adamap/clock`: process frame `frame`, sensed at `stamp_ns`.

    `stop` asks every agent to finish and exit.
    """

    frame: int
    stamp_ns: int
    run_id: str
    stop: bool = False

    SPEC: ClassVar = {
        "frame": Num(0, 2**31, integer=True),
        "stamp_ns": Num(0, MAX_STAMP_NS, integer=True),
        "run_id": Text(max_len=128),
        "stop": Flag(),
    }


@dataclass
class FrameDone(Envelope):
    """A vehicle agent's word that its vehicles have published frame `frame` (lock-step)."""

    agent: str
    frame: int
    vehicle_ids: list = field(default_factory=list)

    SPEC: ClassVar = {
        "agent": Text(max_len=128),
        "frame": Num(0, 2**31, integer=True),
        "vehicle_ids": IntList(0, MAX_VEHICLE_ID, 65536),
    }


DECODERS: dict[str, type[Envelope]] = {
    cls.__name__: cls for cls in (VehicleReport, DeliveredReport, MapUpdate, Tick, FrameDone)
}
"""Every top-level message type by name."""
