"""Where a UE's slots come from: its own band (dedicated) or a shared cell's scheduler.

Slot k covers [k slot_s, (k + 1) slot_s) on one global grid. A grant source yields, in order,
the slots a UE may transmit in and the bits each carries (ideal link adaptation on the slot's
SINR including fast fading). `Grants.more(count)` gives the bits of the next `count` granted
slots, continuing where the last call stopped, so a message takes slots until its payload is
through; `slot_of(i)` is the slot of the i-th grant (int or int array) and `commit(i)` says the
message ended in the i-th.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from adamap.channel.fading import ar1_path, jakes_rho_at
from adamap.channel.spectral import CQI_EFFICIENCY, cqi_thresholds_db, spectral_efficiency
from adamap.config import ChannelConfig


def slot_bits(sinr_db, *, config: ChannelConfig):
    """Bits one slot carries over `config.bandwidth_hz` at `sinr_db` (array or scalar)."""
    if config.spectral_efficiency == "cqi":
        thresholds_db, bits = _cqi_slot_bits(config.cqi_gap_db, config.bandwidth_hz, config.slot_ms)
        return bits[thresholds_db.searchsorted(sinr_db, side="right")]
    efficiency = spectral_efficiency(
        sinr_db, method=config.spectral_efficiency, gap_db=config.cqi_gap_db, attenuation=config.shannon_attenuation
    )
    return efficiency * config.bandwidth_hz * config.slot_ms * 1e-3


@lru_cache(maxsize=32)
def _cqi_slot_bits(gap_db: float, bandwidth_hz: float, slot_ms: float) -> tuple[np.ndarray, np.ndarray]:
    """(CQI 1..15 thresholds in dB, bits a slot carries at CQI 0..15): the CQI table per slot."""
    efficiency = np.concatenate([[0.0], CQI_EFFICIENCY])
    return cqi_thresholds_db(gap_db=gap_db), efficiency * bandwidth_hz * slot_ms * 1e-3


@dataclass
class RadioState:
    """What the slots of one UE's message depend on, besides randomness."""

    sinr_db: float
    """Large-scale SINR (path loss, shadowing, noise over the bandwidth), dB."""
    k_linear: float
    """Rician K factor (0 = Rayleigh)."""
    doppler_hz: float
    """Maximum Doppler shift."""


@dataclass
class FadingState:
    """A UE's last fast-fading sample on its own band."""

    h: complex = 0j
    """Scattered component CN(0, 1) at slot `slot`."""
    slot: int | None = None
    """Slot of the sample; None before the first message."""


class DedicatedGrants:
    """Consecutive slots from `start_slot` on the UE's own band, fading continuing `fading`."""

    def __init__(self, *, fading: FadingState, radio: RadioState, start_slot: int, config, rng):
        self._fading, self._radio, self._config, self._rng = fading, radio, config, rng
        self._slot_s = config.slot_ms * 1e-3
        self._rho = jakes_rho_at(doppler_hz=radio.doppler_hz, dt_s=self._slot_s)
        self._specular = math.sqrt(radio.k_linear / (radio.k_linear + 1.0))
        self._scattered = math.sqrt(1.0 / (radio.k_linear + 1.0))
        self._first_slot = self._next_slot = start_slot
        self._h_last, self._slot_last = fading.h, fading.slot
        self._h_all: list[np.ndarray] = []

    def more(self, count: int) -> np.ndarray:
        """The bits (float) of the next `count` slots."""
        if self._slot_last is None:
            rho_first = 0.0
        else:
            rho_first = jakes_rho_at(doppler_hz=self._radio.doppler_hz, dt_s=(self._next_slot - self._slot_last) * self._slot_s)
        h = ar1_path(self._h_last, rho_first=rho_first, rho=self._rho, count=count, rng=self._rng)
        self._h_all.append(h)
        self._next_slot += count
        self._h_last, self._slot_last = complex(h[-1]), self._next_slot - 1
        gain = np.abs(self._specular + self._scattered * h) ** 2  # fading.rician_gain
        gain_db = np.log10(gain)
        gain_db *= 10.0
        gain_db += self._radio.sinr_db
        return slot_bits(gain_db, config=self._config)

    def slot_of(self, index):
        """The slot of grant `index` (int or int array)."""
        return self._first_slot + index

    def commit(self, last: int) -> None:
        """Keep the fading of grant `last` as the UE's state (the slots after it went unused)."""
        h = self._h_all[0] if len(self._h_all) == 1 else np.concatenate(self._h_all)
        self._fading.h = complex(h[last])
        self._fading.slot = self._first_slot + last
