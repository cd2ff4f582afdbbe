"""The constant-velocity Kalman model of the map's trajectories, batched over objects.

State [X, Y, dX, dY] (metres, m/s), the paper's trajectory model. The functions here are the
filterpy equations (`filterpy.kalman.predict` / `update` with F = F(dt), Q = the discrete white
noise acceleration model ordered [x, y, dx, dy], H = I) applied to M objects at once, so that a
frame of hundreds of objects costs a few numpy calls; `tests/test_mapping_kalman.py` checks that
they agree with filterpy object by object.
"""

from __future__ import annotations

import numpy as np


def transition(dt_s: np.ndarray) -> np.ndarray:
    """(M, 4, 4) constant-velocity transitions F(dt) for (M,) time steps in seconds."""
    dt_s = np.asarray(dt_s, dtype=np.float64)
    F = np.broadcast_to(np.eye(4), (*dt_s.shape, 4, 4)).copy()
    F[..., 0, 2] = dt_s
    F[..., 1, 3] = dt_s
    return F


def process_noise(dt_s: np.ndarray, *, accel_std_mps2: float) -> np.ndarray:
    """(M, 4, 4) discrete white-noise acceleration Q(dt) for state [x, y, dx, dy]."""
    dt_s = np.asarray(dt_s, dtype=np.float64)
    var = accel_std_mps2**2
    Q = np.zeros((*dt_s.shape, 4, 4))
    q_pp, q_pv, q_vv = var * dt_s**4 / 4, var * dt_s**3 / 2, var * dt_s**2
    for axis in (0, 1):
        Q[..., axis, axis] = q_pp
        Q[..., axis, axis + 2] = q_pv
        Q[..., axis + 2, axis] = q_pv
        Q[..., axis + 2, axis + 2] = q_vv
    return Q


def predict(x: np.ndarray, P: np.ndarray, dt_s: np.ndarray, *, accel_std_mps2: float) -> tuple[np.ndarray, np.ndarray]:
    """States (M, 4) and covariances (M, 4, 4) predicted by (M,) seconds each."""
    F = transition(dt_s)
    x_pred = np.einsum("mij,mj->mi", F, x)
    P_pred = F @ P @ np.swapaxes(F, -1, -2) + process_noise(dt_s, accel_std_mps2=accel_std_mps2)
    return x_pred, P_pred


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posterior of (M, 4) states, (M, 4, 4) covariances given full-state measurements z (M, 4), R (M, 4, 4)."""
    K = P @ inv4(P + R)
    x_post = x + np.einsum("mij,mj->mi", K, z - x)
    P_post = P - K @ P
    return x_post, 0.5 * (P_post + np.swapaxes(P_post, -1, -2))


def fuse_measurements(
    z: np.ndarray, R: np.ndarray, groups: np.ndarray, *, num_groups: int
) -> tuple[np.ndarray, np.ndarray]:
    """Combine measurements (K, 4) with covariances (K, 4, 4) per group (K,) in information form.

    Returns z (G, 4) and R (G, 4, 4); one update with them equals sequential updates with each
    (independent noise, H = I). Groups without measurements get z = 0 and R = 1e12 I.
    """
    info = inv4(R)
    info_sum = np.zeros((num_groups, 4, 4))
    np.add.at(info_sum, groups, info)
    vec_sum = np.zeros((num_groups, 4))
    np.add.at(vec_sum, groups, np.einsum("kij,kj->ki", info, z))
    empty = ~np.any(info_sum != 0, axis=(1, 2))
    info_sum[empty] = np.eye(4) * 1e-12
    R_fused = inv4(info_sum)
    return np.einsum("gij,gj->gi", R_fused, vec_sum), R_fused


_LAPACK_BELOW = 512
"""Below this many matrices numpy's batched LAPACK inverse is faster than the cofactors (~0.25 ms fixed)."""


def inv4(m: np.ndarray) -> np.ndarray:
    """Inverses of (M, 4, 4) matrices: batched LAPACK for few, vectorised cofactors for many."""
    m = np.asarray(m, np.float64)
    if m.size < _LAPACK_BELOW * 16:
        return np.linalg.inv(m)
    a = np.moveaxis(m.reshape(-1, 16), 1, 0)
    inv = np.empty_like(a)
    inv[0] = a[5]*a[10]*a[15] - a[5]*a[11]*a[14] - a[9]*a[6]*a[15] + a[9]*a[7]*a[14] + a[13]*a[6]*a[11] - a[13]*a[7]*a[10]
    inv[4] = -a[4]*a[10]*a[15] + a[4]*a[11]*a[14] + a[8]*a[6]*a[15] - a[8]*a[7]*a[14] - a[12]*a[6]*a[11] + a[12]*a[7]*a[10]
    inv[8] = a[4]*a[9]*a[15] - a[4]*a[11]*a[13] - a[8]*a[5]*a[15] + a[8]*a[7]*a[13] + a[12]*a[5]*a[11] - a[12]*a[7]*a[9]
    inv[12] = -a[4]*a[9]*a[14] + a[4]*a[10]*a[13] + a[8]*a[5]*a[14] - a[8]*a[6]*a[13] - a[12]*a[5]*a[10] + a[12]*a[6]*a[9]
    inv[1] = -a[1]*a[10]*a[15] + a[1]*a[11]*a[14] + a[9]*a[2]*a[15] - a[9]*a[3]*a[14] - a[13]*a[2]*a[11] + a[13]*a[3]*a[10]
    inv[5] = a[0]*a[10]*a[15] - a[0]*a[11]*a[14] - a[8]*a[2]*a[15] + a[8]*a[3]*a[14] + a[12]*a[2]*a[11] - a[12]*a[3]*a[10]
    inv[9] = -a[0]*a[9]*a[15] + a[0]*a[11]*a[13] + a[8]*a[1]*a[15] - a[8]*a[3]*a[13] - a[12]*a[1]*a[11] + a[12]*a[3]*a[9]
    inv[13] = a[0]*a[9]*a[14] - a[0]*a[10]*a[13] - a[8]*a[1]*a[14] + a[8]*a[2]*a[13] + a[12]*a[1]*a[10] - a[12]*a[2]*a[9]
    inv[2] = a[1]*a[6]*a[15] - a[1]*a[7]*a[14] - a[5]*a[2]*a[15] + a[5]*a[3]*a[14] + a[13]*a[2]*a[7] - a[13]*a[3]*a[6]
    inv[6] = -a[0]*a[6]*a[15] + a[0]*a[7]*a[14] + a[4]*a[2]*a[15] - a[4]*a[3]*a[14] - a[12]*a[2]*a[7] + a[12]*a[3]*a[6]
    inv[10] = a[0]*a[5]*a[15] - a[0]*a[7]*a[13] - a[4]*a[1]*a[15] + a[4]*a[3]*a[13] + a[12]*a[1]*a[7] - a[12]*a[3]*a[5]
    inv[14] = -a[0]*a[5]*a[14] + a[0]*a[6]*a[13] + a[4]*a[1]*a[14] - a[4]*a[2]*a[13] - a[12]*a[1]*a[6] + a[12]*a[2]*a[5]
    inv[3] = -a[1]*a[6]*a[11] + a[1]*a[7]*a[10] + a[5]*a[2]*a[11] - a[5]*a[3]*a[10] - a[9]*a[2]*a[7] + a[9]*a[3]*a[6]
    inv[7] = a[0]*a[6]*a[11] - a[0]*a[7]*a[10] - a[4]*a[2]*a[11] + a[4]*a[3]*a[10] + a[8]*a[2]*a[7] - a[8]*a[3]*a[6]
    inv[11] = -a[0]*a[5]*a[11] + a[0]*a[7]*a[9] + a[4]*a[1]*a[11] - a[4]*a[3]*a[9] - a[8]*a[1]*a[7] + a[8]*a[3]*a[5]
    inv[15] = a[0]*a[5]*a[10] - a[0]*a[6]*a[9] - a[4]*a[1]*a[10] + a[4]*a[2]*a[9] + a[8]*a[1]*a[6] - a[8]*a[2]*a[5]
    det = a[0] * inv[0] + a[1] * inv[4] + a[2] * inv[8] + a[3] * inv[12]
    return np.moveaxis(inv / det, 0, 1).reshape(np.shape(m))
