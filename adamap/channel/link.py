"""Uplink link budget of UEs towards every base station, with spatially consistent state.

Per UE and base station the state holds three standard-normal processes in distance moved: the
LOS-state latent (a UE is in LOS of a base station when Phi(z) < P_LOS(d2D), so its LOS state
changes smoothly as it moves and P(LOS) holds over the population) and the LOS and NLOS
shadowing. The UE attaches to the strongest cell (largest mean received power). Powers in dBm.

The array functions (`step_latents`, `link_budgets`) work on a batch of UEs at once, for the
channel model's per-frame path; `LinkState` and the functions on it are the same for one UE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.special import erfc

from adamap.channel import pathloss
from adamap.config import ChannelConfig

THERMAL_NOISE_DBM_PER_HZ = -174.0
_INV_SQRT2 = 1.0 / math.sqrt(2.0)
LATENTS = 3
"""Rows of a UE's latents: the LOS-state latent, the LOS shadowing, the NLOS shadowing."""


def noise_dbm(*, bandwidth_hz: float, noise_figure_db: float) -> float:
    """Thermal noise -174 dBm/Hz + NF + 10 log10(B)."""
    return THERMAL_NOISE_DBM_PER_HZ + noise_figure_db + 10.0 * math.log10(bandwidth_hz)


def _correlation_m(config: ChannelConfig) -> np.ndarray:
    """Correlation distances of the three latents, shape (3,)."""
    return np.array([config.los_corr_m, config.sf_corr_los_m, config.sf_corr_nlos_m])


def step_latents(latents: np.ndarray, *, moved_m: np.ndarray, normals: np.ndarray, config: ChannelConfig) -> np.ndarray:
    """Latents (n, 3, num_bs) after moving `moved_m` (n,): z' = R z + sqrt(1 - R^2) n (Gudmundson).

    R = exp(-moved / the latent's correlation distance); `normals` (n, 3, num_bs) are N(0, 1).
    """
    r = np.exp(-moved_m[:, None] / _correlation_m(config)[None, :])[:, :, None]
    return r * latents + np.sqrt(1.0 - r * r) * normals


def predicted_latents(latents: np.ndarray, *, moved_m: np.ndarray, config: ChannelConfig) -> np.ndarray:
    """The conditional mean of `latents` (n, 3, num_bs) after moving `moved_m` (n,): R z."""
    return np.exp(-moved_m[:, None] / _correlation_m(config)[None, :])[:, :, None] * latents


@dataclass(frozen=True)
class LinkBudgets:
    """The large-scale links of n UEs towards their serving base stations (arrays of shape (n,))."""

    cell_id: np.ndarray
    """Index of the serving base station in `ChannelConfig.bs_positions` (int)."""
    los: np.ndarray
    """Line of sight to the serving base station (bool)."""
    distance_m: np.ndarray
    """2D distance to the serving base station."""
    path_loss_db: np.ndarray
    """Path loss to the serving base station."""
    shadowing_db: np.ndarray
    """Shadow fading added to the path loss."""
    rx_power_dbm: np.ndarray
    """Mean received power at the serving base station."""


def link_budgets(position_m: np.ndarray, latents: np.ndarray, *, config: ChannelConfig) -> LinkBudgets:
    """Path loss, LOS state and shadowing of n UEs towards every BS; the strongest one serves.

    `position_m` (n, 2), `latents` (n, 3, num_bs). Per base station: in LOS when Phi(los_z) <
    P_LOS(d2D); the shadowing is sigma z of that state.
    """
    bs = _bs_positions(tuple(map(tuple, config.bs_positions)))
    dx, dy = bs[None, :, 0] - position_m[:, 0:1], bs[None, :, 1] - position_m[:, 1:2]
    d2d = np.sqrt(dx * dx + dy * dy)
    los = 0.5 * erfc(-latents[:, 0] * _INV_SQRT2) < pathloss.los_probability(d2d)
    pl = pathloss.path_loss_db(d2d, los, carrier_hz=config.carrier_hz, bs_height_m=config.bs_height_m, ue_height_m=config.ue_height_m)
    sf = np.where(los, pathloss.SIGMA_SF_LOS_DB * latents[:, 1], pathloss.SIGMA_SF_NLOS_DB * latents[:, 2])
    rx = (config.ue_power_dbm + config.bs_gain_dbi) - pl - sf
    if bs.shape[0] == 1:
        return LinkBudgets(np.zeros(len(rx), np.int64), los[:, 0], d2d[:, 0], pl[:, 0], sf[:, 0], rx[:, 0])
    best = rx.argmax(axis=1)  # the first of equals, like a scan keeping the strict maximum
    rows = np.arange(len(best))
    return LinkBudgets(best, los[rows, best], d2d[rows, best], pl[rows, best], sf[rows, best], rx[rows, best])


@lru_cache(maxsize=8)
def _bs_positions(bs_positions: tuple) -> np.ndarray:
    """The base stations' (x, y), shape (num_bs, 2) (cached per config's tuple)."""
    return np.asarray(bs_positions, dtype=float).reshape(-1, 2)


def mean_sinr_db(rx_power_dbm, *, bandwidth_hz: float, config: ChannelConfig):
    """Large-scale SINR over `bandwidth_hz`: received power over noise plus interference margin."""
    noise = noise_dbm(bandwidth_hz=bandwidth_hz, noise_figure_db=config.noise_figure_db)
    return rx_power_dbm - noise - config.interference_margin_db


@dataclass
class LinkState:
    """One UE's large-scale state."""

    position_m: tuple[float, float]
    """Last position (x, y), metres."""
    latents: np.ndarray
    """(3, num_bs): the LOS-state latent, the LOS and the NLOS shadowing per base station."""


@dataclass(frozen=True)
class LinkBudget:
    """The large-scale link of one UE at one position (no fast fading)."""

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
    return LinkState(_xy(position_m), rng.standard_normal(LATENTS * num_bs).reshape(LATENTS, num_bs))


def median_link_state(*, position_m, num_bs: int) -> LinkState:
    """The state of a UE never seen: every latent at its median 0."""
    return LinkState(_xy(position_m), np.zeros((LATENTS, num_bs)))


def _moved_m(state: LinkState, position_m: tuple[float, float]) -> np.ndarray:
    return np.hypot([position_m[0] - state.position_m[0]], [position_m[1] - state.position_m[1]])


def moved_state(state: LinkState, *, position_m, config: ChannelConfig, rng: np.random.Generator) -> LinkState:
    """The state after the UE moved to `position_m` (`step_latents`; 3 * num_bs normals in one draw)."""
    position_m = _xy(position_m)
    normals = rng.standard_normal(state.latents.size).reshape(1, *state.latents.shape)
    latents = step_latents(state.latents[None], moved_m=_moved_m(state, position_m), normals=normals, config=config)
    return LinkState(position_m, latents[0])


def predicted_state(state: LinkState, *, position_m, config: ChannelConfig) -> LinkState:
    """The conditional mean of the state at `position_m` (no randomness, no change to `state`)."""
    position_m = _xy(position_m)
    return LinkState(position_m, predicted_latents(state.latents[None], moved_m=_moved_m(state, position_m), config=config)[0])


def link_budget(state: LinkState, *, config: ChannelConfig) -> LinkBudget:
    """`link_budgets` of one UE."""
    b = link_budgets(np.array([state.position_m], dtype=float), state.latents[None], config=config)
    return LinkBudget(int(b.cell_id[0]), bool(b.los[0]), float(b.distance_m[0]), float(b.path_loss_db[0]),
                      float(b.shadowing_db[0]), float(b.rx_power_dbm[0]))
