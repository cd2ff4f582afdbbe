"""Reconstruction quality of the representation module, per object and per level, in metres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.representation.codec import quantize
from adamap.representation.frames import to_metric_box_frame
from adamap.representation.losses import cd_l1, emd_exact, f_score
from adamap.representation.runtime import Representation


@dataclass
class ObjectErrors:
    """Per-object errors (K,) in metres, true scale: CD-L1, exact EMD, F-score at 5 and 10 cm."""

    cd_m: np.ndarray
    emd_m: np.ndarray
    f5: np.ndarray
    f10: np.ndarray


def reconstruct(rep: Representation, clouds: np.ndarray, *, rf: int, precision: str | None = None) -> np.ndarray:
    """Box-frame reconstructions (K, N, 3) of clouds (K, N, 3) through RF `rf`.

    `precision` None decodes the float32 means; "float16" or "int8" decodes what the wire carries.
    """
    latents = np.stack(rep.encode(clouds, [rf] * len(clouds)))
    if precision is not None:
        latents = quantize(latents, precision=precision)
    return rep.decode(list(latents), [rf] * len(clouds))


EMD_POINTS = 256
"""Points of the random subsamples on which evaluation solves the exact EMD (None: all points)."""


def object_errors(clouds: np.ndarray, recon: np.ndarray, sizes: np.ndarray, *, with_emd: bool = True, emd_points: int | None = EMD_POINTS) -> ObjectErrors:
    """Errors of reconstructions against inputs, both (K, N, 3) box frame, box `sizes` (K, 3)."""
    rng = np.random.default_rng(0)
    truth_m = to_metric_box_frame(clouds, size=sizes)
    recon_m = to_metric_box_frame(recon, size=sizes)
    count = len(clouds)
    cd = np.array([cd_l1(truth_m[i], recon_m[i]) for i in range(count)])
    emd = np.array([emd_exact(truth_m[i], recon_m[i], points=emd_points, rng=rng) for i in range(count)]) if with_emd else np.full(count, np.nan)
    f5 = np.array([f_score(truth_m[i], recon_m[i], tau=0.05) for i in range(count)])
    f10 = np.array([f_score(truth_m[i], recon_m[i], tau=0.10) for i in range(count)])
    return ObjectErrors(cd_m=cd, emd_m=emd, f5=f5, f10=f10)


def summarize(errors: ObjectErrors) -> dict:
    """Mean and 95th percentile of the errors of one level."""
    return {
        "objects": int(len(errors.cd_m)),
        "cd_l1_m_mean": float(errors.cd_m.mean()),
        "cd_l1_m_p95": float(np.percentile(errors.cd_m, 95)),
        "emd_m_mean": float(np.nanmean(errors.emd_m)) if np.isfinite(errors.emd_m).any() else None,
        "fscore_5cm": float(errors.f5.mean()),
        "fscore_10cm": float(errors.f10.mean()),
    }


def evaluate(rep: Representation, clouds: np.ndarray, sizes: np.ndarray, *, precision: str | None = None, with_emd: bool = True,
             snap=None) -> dict:
    """Summary per RF (keyed by str(rf)) on clouds (K, N, 3) with box `sizes` (K, 3); `snap`
    (reconstructions -> the same) applied to the reconstructions first, as the edge does."""
    snap = snap or (lambda recon: recon)
    return {
        str(rf): summarize(object_errors(clouds, snap(reconstruct(rep, clouds, rf=rf, precision=precision)), sizes, with_emd=with_emd))
        for rf in rep.rfs
    }
