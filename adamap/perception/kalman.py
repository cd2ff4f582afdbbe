"""The constant-velocity Kalman filter of the tracker, as pure functions over many tracks.

State [X, Y, dX, dY] (metres, metres per second) in the world frame; the measurement is a
detected centre [X, Y]. The functions take stacked states (K, 4) and covariances (K, 4, 4),
so one call advances every track; filterpy builds the process noise, and the tests check that
these functions agree with filterpy's `KalmanFilter` track by track.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise

MEASURE_POSITION = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
"""H: the measurement takes the position out of the state."""


@dataclass
class MotionModel:
    """Matrices of the constant-velocity model for one time step.

    `F` (4, 4) transition, `Q` (4, 4) process noise, `H` (2, 4) measurement, `R` (2, 2)
    measurement noise.
    """

    F: np.ndarray
    Q: np.ndarray
    H: np.ndarray
    R: np.ndarray


def constant_velocity(dt_s: float, *, accel_noise: float, measurement_noise_m: float) -> MotionModel:
    """The model for a step of `dt_s` seconds with white acceleration noise (m/s^2)."""
    transition = np.eye(4)
    transition[0, 2] = transition[1, 3] = dt_s
    noise = Q_discrete_white_noise(dim=2, dt=dt_s, var=accel_noise**2, block_size=2, order_by_dim=False)
    return MotionModel(transition, noise, MEASURE_POSITION, np.eye(2) * measurement_noise_m**2)


def initial_state(
    position: np.ndarray, *, position_std_m: float, velocity_std_mps: float = 10.0
) -> tuple[np.ndarray, np.ndarray]:
    """State (K, 4) and covariance (K, 4, 4) of new tracks at positions (K, 2), at rest."""
    position = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    state = np.column_stack([position, np.zeros_like(position)])
    variances = [position_std_m**2] * 2 + [velocity_std_mps**2] * 2
    return state, np.broadcast_to(np.diag(variances), (len(position), 4, 4)).copy()


def predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One prediction step of every track: states (K, 4), covariances (K, 4, 4)."""
    return x @ F.T, F @ P @ F.T + Q


def update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One measurement update of every track with its measurement z (K, 2)."""
    innovation = z - x @ H.T
    S = H @ P @ H.T + R
    gain = P @ H.T @ _inverse_2x2(S)
    x = x + np.einsum("kij,kj->ki", gain, innovation)
    identity_minus_kh = np.eye(4) - gain @ H
    P = identity_minus_kh @ P @ identity_minus_kh.transpose(0, 2, 1) + gain @ R @ gain.transpose(0, 2, 1)
    return x, P


def _inverse_2x2(S: np.ndarray) -> np.ndarray:
    """Inverses of many 2x2 matrices (K, 2, 2) in closed form (np.linalg.inv costs more on small ones)."""
    a, b, c, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
    inverse = np.empty_like(S)
    determinant = a * d - b * c
    inverse[:, 0, 0], inverse[:, 0, 1], inverse[:, 1, 0], inverse[:, 1, 1] = d, -b, -c, a
    return inverse / determinant[:, None, None]
