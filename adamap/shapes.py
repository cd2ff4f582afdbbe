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

from adamap.representation.codec import decode_latent, encode_latent
from adamap.representation.frames import resample, to_box_frame
from adamap.schema import ObjectDescriptor

ZSTD_LEVEL = 3
INT16_STEP_M = 0.01
_compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
_decompressor = zstandard.ZstdDecompressor()
MAX_RAW_POINTS = 65536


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


def decode_raw(data: bytes, *, center: np.ndarray, codec: str) -> np.ndarray:
    """(N, 3) world points of a raw-point shape; raises ShapeError when malformed."""
    itemsize = 4 if codec == "zstd-float32" else 2
    try:
        raw = _decompressor.decompress(data, max_output_size=MAX_RAW_POINTS * 3 * itemsize)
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

    def box_cloud(self, request: ShapeRequest) -> np.ndarray:
        """(num_points, 3) the object's cloud in its box frame, resampled."""
        box = to_box_frame(request.points_world[:, :3], center=request.center_m, size=request.size_m, yaw=request.yaw_rad)
        return resample(box, self.num_points, rng=self._rng)

    def encode(self, requests: list[ShapeRequest]) -> list[bytes]:
        """Shape bytes per request, in order."""
        out: list[bytes] = [b""] * len(requests)
        vae = [i for i, r in enumerate(requests) if r.codec.startswith("vae") and len(r.points_world)]
        if vae:
            clouds = np.stack([self.box_cloud(requests[i]) for i in vae]).astype(np.float32)
            latents = self.representation.encode(clouds, [requests[i].rf for i in vae])
            for i, mu in zip(vae, latents):
                out[i] = encode_latent(mu, precision=requests[i].codec.removeprefix("vae-"))
        for i, request in enumerate(requests):
            if request.codec.startswith("zstd"):
                out[i] = encode_raw(request.points_world, center=request.center_m, codec=request.codec)
        return out


class ShapeDecoder:
    """The edge side: box-frame clouds of a batch of descriptors (None where there is no shape)."""

    def __init__(self, representation, *, refuse=None):
        self.representation = representation
        self._refuse = refuse

    def decode(self, descriptors: list[ObjectDescriptor]) -> list[np.ndarray | None]:
        out: list[np.ndarray | None] = [None] * len(descriptors)
        vae, latents = [], []
        for i, d in enumerate(descriptors):
            try:
                if d.shape_codec.startswith("vae"):
                    latents.append(decode_latent(d.shape, rf=d.rf, precision=d.shape_codec.removeprefix("vae-")))
                    vae.append(i)
                elif d.shape_codec.startswith("zstd"):
                    world = decode_raw(d.shape, center=d.center_m, codec=d.shape_codec)
                    out[i] = to_box_frame(world, center=d.center_m, size=d.size_m, yaw=d.yaw_rad) if len(world) else None
            except (ValueError, ShapeError) as error:
                if self._refuse is not None:
                    self._refuse(f"shape of track {d.track_id}", str(error))
        if vae:
            clouds = self.representation.decode(latents, [descriptors[i].rf for i in vae])
            for i, cloud in zip(vae, clouds):
                out[i] = cloud
        return out
