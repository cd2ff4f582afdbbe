"""Uplink link budget of one UE towards every base station, with spatially consistent state.

Per UE and base station the state holds three standard-normal processes in distance moved: the
LOS-state latent (a UE is in LOS of a base station when Phi(z) < P_LOS(d2D), so its LOS state
changes smoothly as it moves and P(LOS) holds over the population) and the LOS and NLOS
shadowing. The UE attaches to the strongest cell (largest mean received power). Powers in dBm.
The per-message functions here work on floats (a handful of base stations), not numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adamap.channel import pathloss
from adamap.config import ChannelConfig

THERMAL_NOISE_DBM_PER_HZ = -174.0
_INV_SQRT2 = 1.0 / math.sqrt(2.0)


def noise_dbm(*, bandwidth_hz: float, noise_figure_db: float) -> float:
    """Thermal noise -174 dBm/Hz + NF + 10 log10(B)."""
    return THERMAL_NOISE_DBM_PER_HZ + noise_figure_db + 10.0 * math.log10(bandwidth_hz)


@dataclass
class LinkState:
    """One UE's large-scale state; the latents are tuples of floats, one per base station."""

    position_m: tuple[float, float]
    """Last position (x, y), metres."""
    los_z: tuple[float, ...]
    """Latent of the LOS state per base station."""
    sf_los_z: tuple[float, ...]
    """Standard-normal LOS shadowing per base station."""
    sf_nlos_z: tuple[float, ...]
    """Standard-normal NLOS shadowing per base station."""


@dataclass(frozen=True)
class LinkBudget:
    """The large-scale link of a UE at one position (no fast fading)."""

    cell_id: int
    """Index of the serving base station in `ChannelConfig.bs_positions`."""
    los: bool
    """Line of sight to the serving base station."""
    distance_m: float
    """2D distance to the serving base station."""
    path_loss_db: float
    """Path loss to the serving base station."""
    shadowing_db: float
    """Shadow fading added to the path loss."""
    rx_power_dbm: float
    """Mean received power at the serving base station."""


def _xy(position_m) -> tuple[float, float]:
    return float(position_m[0]), float(position_m[1])


def new_link_state(*, position_m, num_bs: int, rng: np.random.Generator) -> LinkState:
    """A UE's state at first sight: the latents drawn from their stationary N(0, 1)."""
    draws = rng.standard_normal(3 * num_bs).tolist()
    return LinkState(_xy(position_m), tuple(draws[:num_bs]), tuple(draws[num_bs : 2 * num_bs]), tuple(draws[2 * num_bs :]))


def median_link_state(*, position_m, num_bs: int) -> LinkState:
    """The state of a UE never seen: every latent at its median 0."""
    zeros = (0.0,) * num_bs
    return LinkState(_xy(position_m), zeros, zeros, zeros)


def _moved_m(state: LinkState, position_m: tuple[float, float]) -> float:
    return math.hypot(position_m[0] - state.position_m[0], position_m[1] - state.position_m[1])


def moved_state(state: LinkState, *, position_m, config: ChannelConfig, rng: np.random.Generator) -> LinkState:
    """The state after the UE moved to `position_m` (Gudmundson steps over the distance).

    Each latent steps z' = R z + sqrt(1 - R^2) n with R = exp(-moved / its correlation distance);
    the 3 * num_bs normals n come in one draw (LOS latents, then LOS, then NLOS shadowing).
    """
    position_m = _xy(position_m)
    moved = _moved_m(state, position_m)
    num_bs = len(state.los_z)
    draws = rng.standard_normal(3 * num_bs).tolist()
    latents = []
    for row, (z, corr_m) in enumerate(((state.los_z, config.los_corr_m), (state.sf_los_z, config.sf_corr_los_m),
                                        (state.sf_nlos_z, config.sf_corr_nlos_m))):
        r = math.exp(-moved / corr_m)
        q = math.sqrt(1.0 - r * r)
        latents.append(tuple(r * zi + q * n for zi, n in zip(z, draws[row * num_bs : (row + 1) * num_bs])))
    return LinkState(position_m, *latents)


def predicted_state(state: LinkState, *, position_m, config: ChannelConfig) -> LinkState:
    """The conditional mean of the state at `position_m` (no randomness, no change to `state`)."""
    position_m = _xy(position_m)
    moved = _moved_m(state, position_m)

    def decayed(z: tuple[float, ...], corr_m: float) -> tuple[float, ...]:
        r = math.exp(-moved / corr_m)
        return tuple(r * zi for zi in z)

    return LinkState(position_m, decayed(state.los_z, config.los_corr_m), decayed(state.sf_los_z, config.sf_corr_los_m),
                     decayed(state.sf_nlos_z, config.sf_corr_nlos_m))


def link_budget(state: LinkState, *, config: ChannelConfig) -> LinkBudget:
    """Path loss, LOS state and shadowing towards every BS; the strongest one serves.

    Per base station: in LOS when Phi(los_z) < P_LOS(d2D); the shadowing is sigma z of that state.
    """
    umi = pathloss.umi_link(carrier_hz=config.carrier_hz, bs_height_m=config.bs_height_m, ue_height_m=config.ue_height_m)
    x, y = state.position_m
    eirp_dbm = config.ue_power_dbm + config.bs_gain_dbi
    best = None
    for i, (bs_x, bs_y) in enumerate(config.bs_positions):
        dx, dy = bs_x - x, bs_y - y
        d2d = math.sqrt(dx * dx + dy * dy)
        los = 0.5 * math.erfc(-state.los_z[i] * _INV_SQRT2) < pathloss.los_probability_at(d2d)
        pl = umi.path_loss_db(d2d, los)
        sf = pathloss.SIGMA_SF_LOS_DB * state.sf_los_z[i] if los else pathloss.SIGMA_SF_NLOS_DB * state.sf_nlos_z[i]
        rx = eirp_dbm - pl - sf
        if best is None or rx > best[5]:
            best = (i, los, d2d, pl, sf, rx)
    return LinkBudget(*best)


def mean_sinr_db(budget: LinkBudget, *, bandwidth_hz: float, config: ChannelConfig) -> float:
    """Large-scale SINR over `bandwidth_hz`: received power over noise plus interference margin."""
    noise = noise_dbm(bandwidth_hz=bandwidth_hz, noise_figure_db=config.noise_figure_db)
    return budget.rx_power_dbm - noise - config.interference_margin_db
