"""Where a batch of messages' slots come from: each UE's own band (dedicated) or a shared cell.

Slot k covers [k slot_s, (k + 1) slot_s) on one global grid. A slot source serves a batch of
messages, one row each, and yields in order the slots each may transmit in and the bits each
slot carries (ideal link adaptation on the slot's SINR including fast fading):

- `more(rows, counts)` gives the bits of the next `counts[i]` granted slots of message
  `rows[i]`, continuing where its last call stopped: an array (len(rows), max(counts)), zero
  after each row's count;
- `slot_of(rows, index)` is the slot of each row's `index`-th grant;
- `commit(rows, last)` says each message ended in its `last`-th grant.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from adamap.channel.fading import ar1_paths, complex_normal_rows, jakes_rho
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
class RadioStates:
    """`RadioState` of a batch of messages, arrays of shape (n,)."""

    sinr_db: np.ndarray
    """Large-scale SINR, dB."""
    k_linear: np.ndarray
    """Rician K factor (0 = Rayleigh)."""
    doppler_hz: np.ndarray
    """Maximum Doppler shift."""

    def one(self, row: int) -> RadioState:
        """The radio state of message `row`."""
        return RadioState(float(self.sinr_db[row]), float(self.k_linear[row]), float(self.doppler_hz[row]))


class DedicatedSlots:
    """Consecutive slots from each message's start slot on its UE's own band.

    Each UE's fast fading continues its last sample `h_prev` (at slot `slot_prev`; `faded` False
    for a UE that never sent, whose first sample is fresh). After `commit`, `h_end` and
    `slot_end` hold each UE's fading at the last slot its message used.
    """

    def __init__(self, *, h_prev: np.ndarray, slot_prev: np.ndarray, faded: np.ndarray, radio: RadioStates,
                 start_slot: np.ndarray, gens: list, config: ChannelConfig):
        slot_s = config.slot_ms * 1e-3
        self._config, self._gens, self._start, self._sinr_db = config, gens, start_slot, radio.sinr_db
        self._rho = jakes_rho(doppler_hz=radio.doppler_hz, dt_s=slot_s)
        gap_s = (start_slot - np.where(faded, slot_prev, start_slot)) * slot_s
        self._rho_next = np.where(faded, jakes_rho(doppler_hz=radio.doppler_hz, dt_s=gap_s), 0.0)
        self._h_last = np.array(h_prev, dtype=complex)
        self._specular = np.sqrt(radio.k_linear / (radio.k_linear + 1.0))
        self._scattered = np.sqrt(1.0 / (radio.k_linear + 1.0))
        n = len(start_slot)
        self._taken, self._offset = np.zeros(n, np.int64), np.zeros(n, np.int64)
        self._chunk, self._chunk_row = np.zeros(n, np.int64), np.zeros(n, np.int64)
        self._paths: list[np.ndarray] = []
        self.h_end = self._h_last.copy()
        self.slot_end = np.zeros(n, np.int64)

    def more(self, rows: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """The bits (float) of the next `counts` slots of each of `rows`, zero after each count."""
        width = int(counts.max())
        w = complex_normal_rows([self._gens[row] for row in rows.tolist()], counts, width)
        h = ar1_paths(w, h_prev=self._h_last[rows], rho_first=self._rho_next[rows], rho=self._rho[rows], counts=counts)
        index = np.arange(len(rows))
        self._h_last[rows], self._rho_next[rows] = h[index, counts - 1], self._rho[rows]
        self._chunk[rows], self._chunk_row[rows], self._offset[rows] = len(self._paths), index, self._taken[rows]
        self._taken[rows] += counts
        self._paths.append(h)
        gain = np.abs(self._specular[rows, None] + self._scattered[rows, None] * h) ** 2  # fading.rician_gain
        gain_db = np.log10(np.maximum(gain, 1e-300, out=gain))  # (a gain of 0 carries nothing either way)
        gain_db *= 10.0
        gain_db += self._sinr_db[rows, None]
        bits = slot_bits(gain_db, config=self._config)
        bits[np.arange(width)[None, :] >= counts[:, None]] = 0.0
        return bits

    def slot_of(self, rows: np.ndarray, index):
        """The slot of each row's grant `index` (int array)."""
        return self._start[rows] + index

    def commit(self, rows: np.ndarray, last: np.ndarray) -> None:
        """Keep the fading of each row's grant `last` (always in its latest chunk) as its UE's state."""
        chunks = self._chunk[rows]
        for chunk in range(int(chunks.min()), int(chunks.max()) + 1):
            mine = chunks == chunk
            at = rows[mine]
            self.h_end[at] = self._paths[chunk][self._chunk_row[at], last[mine] - self._offset[at]]
        self.slot_end[rows] = self._start[rows] + last


class SharedSlots:
    """One message's view of its cell's schedule from `start_slot` (a batch of one row)."""

    def __init__(self, cell, *, ue_id: int, start_slot: int, rng: np.random.Generator):
        self._cell, self._ue_id, self._start, self._rng = cell, ue_id, start_slot, rng
        self._slots = np.empty(0, np.int64)

    def more(self, rows: np.ndarray, counts: np.ndarray) -> np.ndarray:
        taken = len(self._slots)
        self._slots, bits = self._cell.take(self._ue_id, start_slot=self._start, count=taken + int(counts[0]), rng=self._rng)
        return bits[None, taken:]

    def slot_of(self, rows: np.ndarray, index):
        return self._slots[index]

    def commit(self, rows: np.ndarray, last: np.ndarray) -> None:
        self._cell.consume(self._ue_id, through_slot=int(self._slots[int(last[0])]))
