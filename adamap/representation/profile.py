"""The offline profile dataset D (paper Sec. 4): reconstruction quality and cost per level.

A level is an operating point (RF, precision). For each held-out object the profile records its
raw point count (the paper's auxiliary state s) with the CD, EMD and combined loss
CD + beta * EMD (the paper's fidelity is minus this loss); per level it records the batched
encode and decode time per object. The control plane samples fidelity from it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adamap.representation.codec import PRECISIONS, latent_size_bytes, quantize
from adamap.representation.evaluate import object_errors
from adamap.representation.runtime import WEIGHTS_DIR, Representation

DEFAULT_PROFILE = WEIGHTS_DIR / "profile.npz"


@dataclass
class ProfileLevel:
    """One operating point. Arrays (K,) per held-out object: raw point count, CD-L1 (m),
    exact EMD (m), loss = CD + beta * EMD (m). Times are per object, batched, one thread."""

    rf: int
    precision: str
    latent_bytes: int
    num_points: np.ndarray
    cd_m: np.ndarray
    emd_m: np.ndarray
    loss: np.ndarray
    encode_ms: float
    decode_ms: float


@dataclass
class Profile:
    """Every level of the representation module."""

    levels: list[ProfileLevel]

    def level(self, rf: int, precision: str = "float16") -> ProfileLevel:
        for level in self.levels:
            if level.rf == rf and level.precision == precision:
                return level
        raise KeyError(f"no profile level RF {rf} {precision}")

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {}
        for i, level in enumerate(self.levels):
            for name in ProfileLevel.__dataclass_fields__:
                arrays[f"{i}/{name}"] = np.asarray(getattr(level, name))
        np.savez_compressed(path, count=len(self.levels), **arrays)
        return path


def load_profile(path: str | Path | None = None) -> Profile:
    """The profile at `path` (default: the one shipped with the weights)."""
    with np.load(Path(path) if path else DEFAULT_PROFILE, allow_pickle=False) as data:
        levels = []
        for i in range(int(data["count"])):
            raw = {name: data[f"{i}/{name}"] for name in ProfileLevel.__dataclass_fields__}
            levels.append(ProfileLevel(
                rf=int(raw["rf"]), precision=str(raw["precision"]), latent_bytes=int(raw["latent_bytes"]),
                num_points=raw["num_points"].astype(np.int64), cd_m=raw["cd_m"], emd_m=raw["emd_m"], loss=raw["loss"],
                encode_ms=float(raw["encode_ms"]), decode_ms=float(raw["decode_ms"]),
            ))
    return Profile(levels)


def _timed(function, *args) -> tuple[object, float]:
    start = time.perf_counter()
    result = function(*args)
    return result, (time.perf_counter() - start) * 1e3


def profile_level(rep: Representation, clouds: np.ndarray, sizes: np.ndarray, num_points: np.ndarray, *, rf: int, precision: str, beta: float,
                  snap=None, own: list | None = None) -> ProfileLevel:
    """Measure one level on clouds (K, N, 3) box frame with box sizes (K, 3) and raw counts (K,).

    `snap` (box-frame reconstructions (K, N, 3) -> the same) is what the edge does to a decoded
    cloud before it uses it (`scan.snap_box_clouds` with the objects' LiDAR poses); its time is
    part of the decode time. `own` (K clouds): what a vehicle's encoder takes of each object
    (`bench.encoder_clouds`: its own points, at most N), whose encoding is then the one timed."""
    rfs = [rf] * len(clouds)
    rep.decode(rep.encode(clouds[:8], rfs[:8]), rfs[:8])
    latents, encode_ms = _timed(rep.encode, clouds, rfs)
    if own is not None:
        rep.encode_points(own[:8], rfs[:8])
        _, encode_ms = _timed(rep.encode_points, own, rfs)
    wire = list(quantize(np.stack(latents), precision=precision))
    recon, decode_ms = _timed(rep.decode, wire, rfs)
    if snap is not None:
        recon, snap_ms = _timed(snap, recon)
        decode_ms += snap_ms
    errors = object_errors(clouds, recon, sizes)
    return ProfileLevel(
        rf=rf, precision=precision, latent_bytes=latent_size_bytes(rf, precision),
        num_points=np.asarray(num_points, np.int64), cd_m=errors.cd_m, emd_m=errors.emd_m,
        loss=errors.cd_m + beta * errors.emd_m,
        encode_ms=encode_ms / len(clouds), decode_ms=decode_ms / len(clouds),
    )


def build_profile(rep: Representation, clouds: np.ndarray, sizes: np.ndarray, num_points: np.ndarray, *, beta: float = 1e-4, precisions=PRECISIONS,
                  snap=None, own: list | None = None) -> Profile:
    """Every (RF, precision) level of `rep` on the given held-out objects (`snap`, `own` as in
    `profile_level`), its bfloat16 kernels built first as the vehicles and the edge build them."""
    rep.warm_up_encoding()
    rep.warm_up_decoding(rows=(len(clouds),))
    return Profile([
        profile_level(rep, clouds, sizes, num_points, rf=rf, precision=precision, beta=beta, snap=snap, own=own)
        for rf in rep.rfs
        for precision in precisions
    ])
