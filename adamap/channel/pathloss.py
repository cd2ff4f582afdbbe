"""3GPP TR 38.901 (Table 7.4.1-1, 7.4.2-1) UMi street canyon: path loss and LOS probability.

Frequencies in Hz, distances in metres, heights in metres, losses in dB. The model is valid for
10 m <= d2D <= 5 km; closer UEs get the 10 m value.

The functions take numpy arrays (or scalars): curves for plots, and a batch of UEs times base
stations for the channel model.
"""

from __future__ import annotations

import math
import numpy as np

SPEED_OF_LIGHT_MPS = 299_792_458.0
MIN_DISTANCE_M = 10.0
SIGMA_SF_LOS_DB = 4.0
"""Shadow-fading standard deviation in LOS (TR 38.901 Table 7.4.1-1)."""
SIGMA_SF_NLOS_DB = 7.82
"""Shadow-fading standard deviation in NLOS (TR 38.901 Table 7.4.1-1)."""


def breakpoint_distance_m(*, carrier_hz: float, bs_height_m: float, ue_height_m: float) -> float:
    """d'BP = 4 h'BS h'UT fc / c with effective heights h' = h - 1 m."""
    return 4.0 * (bs_height_m - 1.0) * (ue_height_m - 1.0) * carrier_hz / SPEED_OF_LIGHT_MPS


def _distances(d2d_m, bs_height_m: float, ue_height_m: float):
    """(d2D clamped at 10 m, log10 of d3D)."""
    d2d = np.maximum(d2d_m, MIN_DISTANCE_M)
    return d2d, 0.5 * np.log10(d2d * d2d + (bs_height_m - ue_height_m) ** 2)


def los_path_loss_db(d2d_m, *, carrier_hz: float, bs_height_m: float = 10.0, ue_height_m: float = 1.5):
    """PL_UMi-LOS in dB at 2D distance(s) `d2d_m` (array or scalar), with the breakpoint."""
    d2d, log_d3d = _distances(d2d_m, bs_height_m, ue_height_m)
    return _los(d2d, log_d3d, carrier_hz, bs_height_m, ue_height_m)


def _los(d2d, log_d3d, carrier_hz: float, bs_height_m: float, ue_height_m: float):
    frequency_db = 32.4 + 20.0 * math.log10(carrier_hz / 1e9)
    d_bp = breakpoint_distance_m(carrier_hz=carrier_hz, bs_height_m=bs_height_m, ue_height_m=ue_height_m)
    far_offset = 9.5 * math.log10(d_bp**2 + (bs_height_m - ue_height_m) ** 2)
    return np.where(d2d <= d_bp, frequency_db + 21.0 * log_d3d, frequency_db + 40.0 * log_d3d - far_offset)


def nlos_path_loss_db(d2d_m, *, carrier_hz: float, bs_height_m: float = 10.0, ue_height_m: float = 1.5):
    """PL_UMi-NLOS = max(PL_LOS, PL'_NLOS) in dB at 2D distance(s) `d2d_m`."""
    d2d, log_d3d = _distances(d2d_m, bs_height_m, ue_height_m)
    return np.maximum(_los(d2d, log_d3d, carrier_hz, bs_height_m, ue_height_m), _nlos_prime(log_d3d, carrier_hz, ue_height_m))


def _nlos_prime(log_d3d, carrier_hz: float, ue_height_m: float):
    return 35.3 * log_d3d + (22.4 + 21.3 * math.log10(carrier_hz / 1e9) - 0.3 * (ue_height_m - 1.5))


def los_probability(d2d_m):
    """P(LOS) = 1 up to 18 m, else 18/d + exp(-d/36) (1 - 18/d) (TR 38.901 Table 7.4.2-1)."""
    d = np.maximum(d2d_m, 18.0)
    ratio = 18.0 / d
    return ratio + np.exp(-d / 36.0) * (1.0 - ratio)


def path_loss_db(d2d_m, los, *, carrier_hz: float, bs_height_m: float, ue_height_m: float):
    """The LOS or NLOS path loss, chosen element-wise by the boolean `los`."""
    d2d, log_d3d = _distances(d2d_m, bs_height_m, ue_height_m)
    los_db = _los(d2d, log_d3d, carrier_hz, bs_height_m, ue_height_m)
    return np.where(los, los_db, np.maximum(los_db, _nlos_prime(log_d3d, carrier_hz, ue_height_m)))
