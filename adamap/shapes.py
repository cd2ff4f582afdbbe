"""Object shapes on the wire: the vehicle's encoder and the edge's decoder of descriptor shapes.

Codecs (`ObjectDescriptor.shape_codec`):
- "vae-float16" / "vae-int8": the VAE latent of the object's cloud in its box frame, at the
  descriptor's RF; encoded and decoded in batches, one forward pass per RF group.
- "zstd-float32": the object's raw points relative to the box centre (world axes), float32,
  zstd-compressed (lossless up to float32; the VIPS and No_Represent baselines).
- "zstd-int16": the same quantised to 1 cm.
- "none": no shape (box and kinematics only; AdaMap-Reuse).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import zstandard

from adamap.representation.codec import encode_latent, latent_size_bytes
from adamap.representation.frames import resample, to_box_frame
from adamap.schema import SHAPE_CODECS, DescriptorColumns, ObjectDescriptor

ZSTD_LEVEL = 3
INT16_STEP_M = 0.01
_compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
_decompressor = zstandard.ZstdDecompressor()
MAX_RAW_POINTS = 65536
"""Points of one object's raw-point shape at most."""
MAX_AREA_POINTS = 1 << 20
"""Points of a report's `area_points` at most."""


class ShapeError(ValueError):
    """A shape that cannot be decoded."""


def encode_raw(points_world: np.ndarray, *, center: np.ndarray, codec: str) -> bytes:
    """zstd-compressed raw points relative to `center`."""
    relative = np.asarray(points_world, dtype=np.float64)[:, :3] - np.asarray(center)[:3]
    if codec == "zstd-float32":
        return _compressor.compress(relative.astype("<f4").tobytes())
    if codec == "zstd-int16":
        quantised = np.clip(np.round(relative / INT16_STEP_M), -32768, 32767).astype("<i2")
        return _compressor.compress(quantised.tobytes())
    raise ValueError(f"not a raw-point codec: {codec!r}")


def decode_raw(data: bytes, *, center: np.ndarray, codec: str, max_points: int = MAX_RAW_POINTS) -> np.ndarray:
    """(N, 3) world points of a raw-point shape (at most `max_points`); raises ShapeError when malformed."""
    itemsize = 4 if codec == "zstd-float32" else 2
    try:
        raw = _decompressor.decompress(data, max_output_size=max_points * 3 * itemsize)
    except zstandard.ZstdError as error:
        raise ShapeError(f"{codec} shape does not decompress: {error}") from None
    if len(raw) % (3 * itemsize):
        raise ShapeError(f"{codec} shape of {len(raw)} bytes is not whole points")
    if codec == "zstd-float32":
        relative = np.frombuffer(raw, "<f4").reshape(-1, 3).astype(np.float64)
        if not np.isfinite(relative).all():
            raise ShapeError("raw points hold NaN or infinity")
    else:
        relative = np.frombuffer(raw, "<i2").reshape(-1, 3).astype(np.float64) * INT16_STEP_M
    return relative + np.asarray(center)[:3]


@dataclass
class ShapeRequest:
    """One object to encode: its points in the world and its box, with the chosen codec."""

    points_world: np.ndarray
    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float
    codec: str
    rf: int


class ShapeEncoder:
    """The vehicle side: every selected object's shape, VAE latents batched per RF."""

    def __init__(self, representation, *, seed: int = 0):
        self.representation = representation
        self.num_points = representation.num_points
        self._rng = np.random.default_rng(seed)

    def encoder_cloud(self, request: ShapeRequest) -> np.ndarray:
        """(min(M, num_points), 3) what the encoder takes: the object's M points in its box
        frame, a random `num_points` of them when there are more. Its latent is that of the
        cloud resampled to `num_points`, whose repeats the encoder's max pooling ignores
        (`Representation.encode_points`)."""
        box = to_box_frame(request.points_world[:, :3], center=request.center_m, size=request.size_m, yaw=request.yaw_rad)
        return box if len(box) <= self.num_points else resample(box, self.num_points, rng=self._rng)

    def encode(self, requests: list[ShapeRequest]) -> list[bytes]:
        """Shape bytes per request, in order."""
        out: list[bytes] = [b""] * len(requests)
        vae = [i for i, r in enumerate(requests) if r.codec.startswith("vae") and len(r.points_world)]
        if vae:
            clouds = [self.encoder_cloud(requests[i]) for i in vae]
            latents = self.representation.encode_points(clouds, [requests[i].rf for i in vae])
            for i, mu in zip(vae, latents):
                out[i] = encode_latent(mu, precision=requests[i].codec.removeprefix("vae-"))
        for i, request in enumerate(requests):
            if request.codec.startswith("zstd"):
                out[i] = encode_raw(request.points_world, center=request.center_m, codec=request.codec)
        return out


class ShapeDecoder:
    """The edge side: box-frame clouds of a batch of descriptors (None where there is no shape).

    `decode(descriptors)` gives every VAE shape's full cloud (num_points); with `points`, only
    the evenly strided `points` of each cloud that fusion takes (rows `offset % stride ::
    stride`), for which the VAE's last layer computes only those outputs
    (`Representation.decode_points`). Latents are read per (RF, precision) group with one `np.frombuffer`.
    """

    def __init__(self, representation, *, refuse=None):
        self.representation = representation
        self._refuse = refuse

    def decode(self, descriptors: list[ObjectDescriptor] | DescriptorColumns, indices=None, *, points: int | None = None,
               offset: int = 0) -> list[np.ndarray | None]:
        """Box-frame clouds of `descriptors` (a list, or `DescriptorColumns` and the rows
        `indices` of it to decode, default all), in order; None where a descriptor has no shape."""
        columns = descriptors if isinstance(descriptors, DescriptorColumns) else DescriptorColumns.from_descriptors(descriptors)
        rows = np.arange(len(columns)) if indices is None else np.asarray(indices, np.int64)
        out: list[np.ndarray | None] = [None] * len(rows)
        codecs = [SHAPE_CODECS[c] for c in columns.codec[rows].tolist()]
        rf_of = columns.rf[rows].tolist()
        groups: dict[tuple[int, str], list[int]] = {}
        for k, codec in enumerate(codecs):
            if codec.startswith("vae"):
                groups.setdefault((rf_of[k], codec.removeprefix("vae-")), []).append(k)
            elif codec.startswith("zstd"):
                row = int(rows[k])
                center, size, yaw = columns.center_m[row], columns.size_m[row], float(columns.yaw_rad[row])
                try:
                    world = decode_raw(columns.shapes[row], center=center, codec=codec)
                except (ValueError, ShapeError) as error:
                    self._refuse_shape(int(columns.track_id[row]), str(error))
                    continue
                if len(world):
                    cloud = to_box_frame(world, center=center, size=size, yaw=yaw)
                    out[k] = cloud if points is None else _strided(cloud, points, offset)
        vae, latents, rfs = [], [], []
        for (rf, precision), members in groups.items():
            good, mu = self._latents(columns, rows, members, rf=rf, precision=precision)
            vae.extend(good)
            latents.extend(mu)
            rfs.extend([rf] * len(good))
        if vae:
            if points is None:
                clouds = self.representation.decode(latents, rfs)
            else:
                clouds = self.representation.decode_points(latents, rfs, points=points, offset=offset)
            for k, cloud in zip(vae, clouds):
                out[k] = cloud
        return out

    def warm_up(self, *, points: int | None = None) -> None:
        """Build the VAE's decoding kernels for every batch size up front (`Representation.warm_up_decoding`:
        a bfloat16 decode's first call at each size costs about 25 ms here), for full clouds and
        for `points` a cloud."""
        self.representation.warm_up_decoding(points=(points,) if points else ())

    def _latents(self, columns: DescriptorColumns, rows: np.ndarray, members: list[int], *, rf: int,
                 precision: str) -> tuple[list[int], list[np.ndarray]]:
        """The members' latents (float32 rows) that are well formed, refusing the others."""
        shapes = [columns.shapes[int(rows[k])] for k in members]
        tracks = [int(columns.track_id[int(rows[k])]) for k in members]
        try:
            expected = latent_size_bytes(rf, precision)
            if rf not in self.representation.rfs:
                raise ValueError(f"RF {rf} is not one of the decoder's {tuple(self.representation.rfs)}")
        except ValueError as error:
            for track in tracks:
                self._refuse_shape(track, str(error))
            return [], []
        sized = [j for j, shape in enumerate(shapes) if len(shape) == expected]
        for j, shape in enumerate(shapes):
            if len(shape) != expected:
                self._refuse_shape(tracks[j], f"latent of RF {rf} {precision} must be {expected} bytes, got {len(shape)}")
        if not sized:
            return [], []
        raw = b"".join(shapes[j] for j in sized)
        if precision == "float16":
            mu = np.frombuffer(raw, "<f2").reshape(len(sized), -1).astype(np.float32)
        else:
            block = np.frombuffer(raw, np.uint8).reshape(len(sized), expected)
            scale = block[:, :2].copy().view("<f2").astype(np.float32)
            mu = block[:, 2:].view(np.int8).astype(np.float32) * scale
            bad_scale = ~np.isfinite(scale[:, 0]) | (scale[:, 0] < 0)
            mu[bad_scale] = np.nan
        ok = np.isfinite(mu).all(axis=1)
        for j in np.flatnonzero(~ok):
            self._refuse_shape(tracks[sized[j]], "latent has non-finite entries or a bad scale")
        return [members[sized[j]] for j in np.flatnonzero(ok)], list(mu[ok])

    def _refuse_shape(self, track_id: int, reason: str) -> None:
        if self._refuse is not None:
            self._refuse(f"shape of track {track_id}", reason)

def _strided(cloud: np.ndarray, points: int, offset: int) -> np.ndarray:
    """The rows of `cloud` fusion would take: every stride-th from `offset % stride`."""
    stride = max(1, -(-len(cloud) // points))
    return cloud[offset % stride :: stride]
