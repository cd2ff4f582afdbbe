"""Large- and small-scale fading processes: Gudmundson shadowing and Doppler-correlated fading.

Shadowing (and the LOS state's latent Gaussian) follow a Gudmundson AR(1) in distance moved:
z' = R z + sqrt(1 - R^2) N(0, 1), R = exp(-moved / d_corr). Fast fading is a complex Gaussian
h ~ CN(0, 1) with the AR(1) correlation rho = J0(2 pi f_D dt) of Clarke/Jakes between samples dt
apart; its power gain is |sqrt(K/(K+1)) + sqrt(1/(K+1)) h|^2 (Rician with factor K in LOS,
Rayleigh with K = 0 in NLOS), mean 1.

A message's fading path (tens of slots) is the AR(1) filter in closed form, h[n] = rho^n
sum_{k<=n} rho^-k x[k], in blocks of 64 slots each starting from the last one's end: exact and
well conditioned for rho >= 0.5 (per 0.5 ms slot at 3.5 GHz: speeds up to about 150 km/h), and
a batch of messages (one row each) goes through it in a few numpy calls. Faster UEs use lfilter.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.special import j0

from adamap.channel.pathloss import SPEED_OF_LIGHT_MPS

CLOSED_FORM_MAX_SLOTS = 64
CLOSED_FORM_MIN_RHO = 0.5
_STEPS = np.arange(CLOSED_FORM_MAX_SLOTS, dtype=float)
_SQRT_HALF = math.sqrt(0.5)
ONE_DRAW_WIDTH = 256


def doppler_hz(*, speed_mps: float, carrier_hz: float) -> float:
    """Maximum Doppler shift v fc / c."""
    return speed_mps * carrier_hz / SPEED_OF_LIGHT_MPS


def jakes_rho(*, doppler_hz: float, dt_s):
    """Correlation J0(2 pi f_D dt) of the fading between samples dt apart."""
    return j0(2.0 * np.pi * doppler_hz * np.asarray(dt_s, dtype=float))


def complex_normal(rng: np.random.Generator, size) -> np.ndarray:
    """CN(0, 1) samples of shape `size`: all the real parts are drawn, then all the imaginary."""
    shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
    z = rng.standard_normal((2, *shape))
    return (z[0] + 1j * z[1]) * _SQRT_HALF


def complex_normal_rows(gens, counts: np.ndarray, width: int) -> np.ndarray:
    """(len(gens), width): row i holds `complex_normal(gens[i], counts[i])`, zeros after it.

    Up to `ONE_DRAW_WIDTH` slots a row's real and imaginary parts come from one call and are
    gathered into place; longer rows draw them in two calls (the same values either way).
    """
    n = len(counts)
    if width <= ONE_DRAW_WIDTH:
        draws = np.zeros((n, 2 * width))
        for row, (gen, count) in enumerate(zip(gens, counts.tolist())):
            gen.standard_normal(out=draws[row, : 2 * count])
        cols = np.arange(width)[None, :]
        inside = cols < counts[:, None]
        real = np.where(inside, draws[:, :width], 0.0)
        imag = np.where(inside, draws[np.arange(n)[:, None], np.minimum(counts[:, None] + cols, 2 * width - 1)], 0.0)
    else:
        real, imag = np.zeros((n, width)), np.zeros((n, width))
        for row, (gen, count) in enumerate(zip(gens, counts.tolist())):
            gen.standard_normal(out=real[row, :count])  # the two calls draw what one (2, count) call does
            gen.standard_normal(out=imag[row, :count])
    return (real + 1j * imag) * _SQRT_HALF


def ar1_path(h_prev: complex, *, rho_first: float, rho: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` fading samples after state `h_prev`: the first `rho_first` away, then `rho` apart."""
    w = complex_normal(rng, count)[None, :]
    return ar1_paths(w, h_prev=np.array([h_prev]), rho_first=np.array([float(rho_first)]), rho=np.array([float(rho)]),
                     counts=np.array([count]))[0]


def ar1_paths(w: np.ndarray, *, h_prev: np.ndarray, rho_first: np.ndarray, rho: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Fading paths of a batch, in place on the innovations `w` (n, width) complex CN(0, 1).

    Row i: `counts[i]` samples after state `h_prev[i]`, the first `rho_first[i]` away, then
    `rho[i]` apart (entries after `counts[i]` are filled but meaningless). Rows with rho >= 0.5
    use the closed form in blocks of 64 slots; the others the filter.
    """
    w[:, 0] = rho_first * h_prev + np.sqrt(np.maximum(0.0, 1.0 - rho_first**2)) * w[:, 0]
    w[:, 1:] *= np.sqrt(np.maximum(0.0, 1.0 - rho**2))[:, None]
    closed = rho >= CLOSED_FORM_MIN_RHO
    if closed.all():
        _closed_form_blocks(w, rho)
    elif closed.any():
        part = w[closed]
        _closed_form_blocks(part, rho[closed])
        w[closed] = part
    for row in np.flatnonzero(~closed).tolist():
        count = int(counts[row])
        if count > 1:
            w[row, 1:count], _ = _lfilter()([1.0], [1.0, -rho[row]], w[row, 1:count], zi=np.array([rho[row] * w[row, 0]]))
    return w


def _closed_form_blocks(w: np.ndarray, rho: np.ndarray) -> None:
    """h[n] = rho^n sum_{k<=n} rho^-k x[k] over blocks of 64 columns, each continuing the last."""
    powers = rho[:, None] ** _STEPS[None, :]
    for start in range(0, w.shape[1], CLOSED_FORM_MAX_SLOTS):
        block = w[:, start : start + CLOSED_FORM_MAX_SLOTS]
        if start:
            block[:, 0] += rho * w[:, start - 1]
        scale = powers[:, : block.shape[1]]
        path = (block / scale).cumsum(axis=1)
        path *= scale
        block[:] = path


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
        from scipy.stats import rice  # (imported when first needed: scipy.stats costs 0.7 s to import)

        gain = rice.ppf(u, nu / scale, scale=scale) ** 2
    return 10.0 * np.log10(gain)


def _lfilter():
    """scipy.signal.lfilter, imported when first needed (scipy.signal costs 1-2 s to import, and
    only UEs fast enough for the filter path use it)."""
    from scipy.signal import lfilter

    return lfilter
