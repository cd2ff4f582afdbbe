"""The wire format of one latent vector.

Two precisions, so that the control plane has RF x precision operating points:

- ``float16``: the 1024 / RF means as little-endian float16, 2 bytes each.
- ``int8``: a little-endian float16 scale s, then the means as int8 q with mu ~= q * s,
  s = max |mu| / 127 (one scale per vector).

An RF 64 latent is 32 bytes in float16 and 18 bytes in int8.
"""

from __future__ import annotations

import numpy as np

NUM_POINTS = 1024
PRECISIONS = ("float16", "int8")
_SCALE_BYTES = 2


def latent_dim(rf: int) -> int:
    """Entries of a latent at representation factor `rf`."""
    if rf <= 0 or NUM_POINTS % rf:
        raise ValueError(f"RF {rf} does not divide {NUM_POINTS}")
    return NUM_POINTS // rf


def latent_size_bytes(rf: int, precision: str = "float16") -> int:
    """Bytes on the wire of one latent at `rf` and `precision`."""
    dim = latent_dim(rf)
    if precision == "float16":
        return 2 * dim
    if precision == "int8":
        return dim + _SCALE_BYTES
    raise ValueError(f"unknown precision {precision!r} (known: {', '.join(PRECISIONS)})")


def encode_latent(mu: np.ndarray, *, precision: str = "float16") -> bytes:
    """The bytes of latent `mu` (D,) at `precision`."""
    mu = np.asarray(mu, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(mu)):
        raise ValueError("latent has non-finite entries")
    if precision == "float16":
        if np.any(np.abs(mu) > np.finfo(np.float16).max):
            raise ValueError("latent entry out of float16 range")
        return mu.astype("<f2").tobytes()
    if precision == "int8":
        peak = float(np.abs(mu).max()) if mu.size else 0.0
        scale = np.float16(peak / 127.0)
        if not np.isfinite(scale):
            raise ValueError("latent entry out of int8-scale range")
        if scale == 0:
            codes = np.zeros(mu.shape, np.int8)
        else:
            codes = np.clip(np.round(mu / float(scale)), -127, 127).astype(np.int8)
        return np.array([scale], "<f2").tobytes() + codes.tobytes()
    raise ValueError(f"unknown precision {precision!r} (known: {', '.join(PRECISIONS)})")


def decode_latent(data: bytes, *, rf: int, precision: str = "float16") -> np.ndarray:
    """Latent (1024 / rf,) float32 from its bytes; ValueError on a wrong length or bad values."""
    expected = latent_size_bytes(rf, precision)
    if len(data) != expected:
        raise ValueError(f"latent of RF {rf} {precision} must be {expected} bytes, got {len(data)}")
    if precision == "float16":
        mu = np.frombuffer(data, "<f2").astype(np.float32)
    else:
        scale = np.frombuffer(data[:_SCALE_BYTES], "<f2").astype(np.float32)[0]
        if not np.isfinite(scale) or scale < 0:
            raise ValueError(f"bad int8 latent scale {scale}")
        mu = np.frombuffer(data[_SCALE_BYTES:], np.int8).astype(np.float32) * scale
    if not np.all(np.isfinite(mu)):
        raise ValueError("latent has non-finite entries")
    return mu


def quantize(mu: np.ndarray, *, precision: str) -> np.ndarray:
    """What the receiver decodes from `mu` (B, D) sent at `precision` (a wire round trip)."""
    rf = NUM_POINTS // mu.shape[-1]
    return np.stack([decode_latent(encode_latent(row, precision=precision), rf=rf, precision=precision) for row in mu])
