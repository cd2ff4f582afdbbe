"""Where a UE's slots come from: its own band (dedicated) or a shared cell's scheduler.

Slot k covers [k slot_s, (k + 1) slot_s) on one global grid. A grant source yields, in order,
the slots a UE may transmit in and the bits each carries (ideal link adaptation on the slot's
SINR including fast fading). `Grants.more(count)` continues where the last call stopped, so a
message takes slots until its payload is through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.channel.fading import ar1_path, complex_normal, jakes_rho, rician_gain
from adamap.channel.spectral import spectral_efficiency
from adamap.config import ChannelConfig


def slot_bits(sinr_db, *, config: ChannelConfig):
    """Bits one slot carries over `config.bandwidth_hz` at `sinr_db` (array or scalar)."""
    efficiency = spectral_efficiency(
        sinr_db, method=config.spectral_efficiency, gap_db=config.cqi_gap_db, attenuation=config.shannon_attenuation
    )
    return efficiency * config.bandwidth_hz * config.slot_ms * 1e-3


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
        self._next_slot = start_slot
        self._h_last, self._slot_last = fading.h, fading.slot
        self._h_all: list[np.ndarray] = []
        self._first_slot = start_slot

    def more(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """The next `count` slots (int64) and their bits (float)."""
        slot_s = self._config.slot_ms * 1e-3
        if self._slot_last is None:
            rho_first = 0.0
        else:
            rho_first = float(jakes_rho(doppler_hz=self._radio.doppler_hz, dt_s=(self._next_slot - self._slot_last) * slot_s))
        rho = float(jakes_rho(doppler_hz=self._radio.doppler_hz, dt_s=slot_s))
        h = ar1_path(self._h_last, rho_first=rho_first, rho=rho, count=count, rng=self._rng)
        self._h_all.append(h)
        slots = np.arange(self._next_slot, self._next_slot + count, dtype=np.int64)
        self._next_slot += count
        self._h_last, self._slot_last = complex(h[-1]), int(slots[-1])
        gain_db = 10.0 * np.log10(rician_gain(h, k_linear=self._radio.k_linear))
        return slots, slot_bits(self._radio.sinr_db + gain_db, config=self._config)

    def commit(self, last_slot: int) -> None:
        """Keep the fading of slot `last_slot` as the UE's state (the slots after it went unused)."""
        h = np.concatenate(self._h_all)
        self._fading.h = complex(h[last_slot - self._first_slot])
        self._fading.slot = last_slot
