"""Large- and small-scale fading processes: Gudmundson shadowing and Doppler-correlated fading.

Shadowing (and the LOS state's latent Gaussian) follow a Gudmundson AR(1) in distance moved:
z' = R z + sqrt(1 - R^2) N(0, 1), R = exp(-moved / d_corr). Fast fading is a complex Gaussian
h ~ CN(0, 1) with the AR(1) correlation rho = J0(2 pi f_D dt) of Clarke/Jakes between samples dt
apart; its power gain is |sqrt(K/(K+1)) + sqrt(1/(K+1)) h|^2 (Rician with factor K in LOS,
Rayleigh with K = 0 in NLOS), mean 1.

A message's fading path (tens of slots) is the AR(1) filter in closed form, h[n] = rho^n
sum_{k<=n} rho^-k x[k], which is exact and well conditioned for rho >= 0.5 over at most 64 slots
(every Doppler up to ~250 km/h at 3.5 GHz and 0.5 ms slots); longer or faster paths use lfilter.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.signal import lfilter
from scipy.special import j0
from scipy.stats import rice

from adamap.channel.pathloss import SPEED_OF_LIGHT_MPS

CLOSED_FORM_MAX_SLOTS = 64
CLOSED_FORM_MIN_RHO = 0.5
_STEPS = np.arange(CLOSED_FORM_MAX_SLOTS, dtype=float)
_SQRT_HALF = math.sqrt(0.5)


def doppler_hz(*, speed_mps: float, carrier_hz: float) -> float:
    """Maximum Doppler shift v fc / c."""
    return speed_mps * carrier_hz / SPEED_OF_LIGHT_MPS


def jakes_rho(*, doppler_hz: float, dt_s):
    """Correlation J0(2 pi f_D dt) of the fading between samples dt apart."""
    return j0(2.0 * np.pi * doppler_hz * np.asarray(dt_s, dtype=float))


def jakes_rho_at(*, doppler_hz: float, dt_s: float) -> float:
    """`jakes_rho` for one time step (floats in and out)."""
    return float(j0(2.0 * math.pi * doppler_hz * dt_s))


def complex_normal(rng: np.random.Generator, size) -> np.ndarray:
    """CN(0, 1) samples of shape `size`: all the real parts are drawn, then all the imaginary."""
    shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
    z = rng.standard_normal((2, *shape))
    return (z[0] + 1j * z[1]) * _SQRT_HALF


def ar1_path(h_prev: complex, *, rho_first: float, rho: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` fading samples after state `h_prev`: the first `rho_first` away, then `rho` apart."""
    w = complex_normal(rng, count)
    w[0] = rho_first * h_prev + math.sqrt(max(0.0, 1.0 - rho_first**2)) * w[0]
    if count == 1:
        return w
    w[1:] *= math.sqrt(max(0.0, 1.0 - rho**2))
    if count <= CLOSED_FORM_MAX_SLOTS and rho >= CLOSED_FORM_MIN_RHO:
        powers = rho ** _STEPS[:count]
        path = (w / powers).cumsum()
        path *= powers
        return path
    head = w[:1]
    tail, _ = lfilter([1.0], [1.0, -rho], w[1:], zi=np.array([rho * w[0]]))
    return np.concatenate([head, tail])


def rician_gain(h: np.ndarray, *, k_linear: float) -> np.ndarray:
    """Power gain |sqrt(K/(K+1)) + sqrt(1/(K+1)) h|^2 of scattered components `h` (mean 1)."""
    specular = np.sqrt(k_linear / (k_linear + 1.0))
    return np.abs(specular + np.sqrt(1.0 / (k_linear + 1.0)) * h) ** 2


@lru_cache(maxsize=16)
def gain_quantiles_db(k_linear: float, count: int = 64) -> np.ndarray:
    """`count` equal-probability quantiles of the fading power gain in dB, for expectations."""
    u = (np.arange(count) + 0.5) / count
    if k_linear <= 0.0:
        gain = -np.log1p(-u)
    else:
        scale = np.sqrt(0.5 / (k_linear + 1.0))
        nu = np.sqrt(k_linear / (k_linear + 1.0))
        gain = rice.ppf(u, nu / scale, scale=scale) ** 2
    return 10.0 * np.log10(gain)
