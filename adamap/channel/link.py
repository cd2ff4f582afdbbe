"""Uplink link budget of one UE towards every base station, with spatially consistent state.

Per UE and base station the state holds three standard-normal processes in distance moved: the
LOS-state latent (a UE is in LOS of a base station when Phi(z) < P_LOS(d2D), so its LOS state
changes smoothly as it moves and P(LOS) holds over the population) and the LOS and NLOS
shadowing. The UE attaches to the strongest cell (largest mean received power). Powers in dBm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from adamap.channel import pathloss
from adamap.config import ChannelConfig

THERMAL_NOISE_DBM_PER_HZ = -174.0


def noise_dbm(*, bandwidth_hz: float, noise_figure_db: float) -> float:
    """Thermal noise -174 dBm/Hz + NF + 10 log10(B)."""
    return THERMAL_NOISE_DBM_PER_HZ + noise_figure_db + 10.0 * np.log10(bandwidth_hz)


@dataclass
class LinkState:
    """One UE's large-scale state; arrays have shape (num_bs,)."""

    position_m: np.ndarray
    """Last position (x, y), metres, shape (2,)."""
    los_z: np.ndarray
    """Latent of the LOS state per base station."""
    sf_los_z: np.ndarray
    """Standard-normal LOS shadowing per base station."""
    sf_nlos_z: np.ndarray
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


def new_link_state(*, position_m, num_bs: int, rng: np.random.Generator) -> LinkState:
    """A UE's state at first sight: the latents drawn from their stationary N(0, 1)."""
    draws = rng.standard_normal((3, num_bs))
    return LinkState(np.asarray(position_m, dtype=float), draws[0], draws[1], draws[2])


def median_link_state(*, position_m, num_bs: int) -> LinkState:
    """The state of a UE never seen: every latent at its median 0."""
    zeros = np.zeros(num_bs)
    return LinkState(np.asarray(position_m, dtype=float), zeros, zeros.copy(), zeros.copy())


def moved_state(state: LinkState, *, position_m, config: ChannelConfig, rng: np.random.Generator) -> LinkState:
    """The state after the UE moved to `position_m` (Gudmundson steps over the distance)."""
    position_m = np.asarray(position_m, dtype=float)
    dx, dy = position_m - state.position_m
    moved = math.hypot(dx, dy)
    r = np.exp(-moved / np.array([[config.los_corr_m], [config.sf_corr_los_m], [config.sf_corr_nlos_m]]))
    z = np.stack([state.los_z, state.sf_los_z, state.sf_nlos_z])
    z = r * z + np.sqrt(1.0 - r * r) * rng.standard_normal(z.shape)
    return LinkState(position_m, z[0], z[1], z[2])


def predicted_state(state: LinkState, *, position_m, config: ChannelConfig) -> LinkState:
    """The conditional mean of the state at `position_m` (no randomness, no change to `state`)."""
    position_m = np.asarray(position_m, dtype=float)
    moved = float(np.hypot(*(position_m - state.position_m)))
    decay = lambda corr: np.exp(-moved / corr)  # noqa: E731
    return LinkState(
        position_m,
        state.los_z * decay(config.los_corr_m),
        state.sf_los_z * decay(config.sf_corr_los_m),
        state.sf_nlos_z * decay(config.sf_corr_nlos_m),
    )


def link_budget(state: LinkState, *, config: ChannelConfig) -> LinkBudget:
    """Path loss, LOS state and shadowing towards every BS; the strongest one serves."""
    bs = np.asarray(config.bs_positions, dtype=float).reshape(-1, 2)
    diff = bs - state.position_m
    d2d = np.sqrt(diff[:, 0] ** 2 + diff[:, 1] ** 2)
    los = ndtr(state.los_z) < pathloss.los_probability(d2d)
    pl = pathloss.path_loss_db(
        d2d, los, carrier_hz=config.carrier_hz, bs_height_m=config.bs_height_m, ue_height_m=config.ue_height_m
    )
    sf = np.where(los, pathloss.SIGMA_SF_LOS_DB * state.sf_los_z, pathloss.SIGMA_SF_NLOS_DB * state.sf_nlos_z)
    rx = (config.ue_power_dbm + config.bs_gain_dbi) - pl - sf
    cell = int(np.argmax(rx)) if rx.size > 1 else 0
    return LinkBudget(cell, bool(los[cell]), float(d2d[cell]), float(pl[cell]), float(sf[cell]), float(rx[cell]))


def mean_sinr_db(budget: LinkBudget, *, bandwidth_hz: float, config: ChannelConfig) -> float:
    """Large-scale SINR over `bandwidth_hz`: received power over noise plus interference margin."""
    noise = noise_dbm(bandwidth_hz=bandwidth_hz, noise_figure_db=config.noise_figure_db)
    return budget.rx_power_dbm - noise - config.interference_margin_db
