"""A shared cell: its slots are scheduled among the attached UEs (full-buffer, time division).

Each slot of the cell's bandwidth goes to one attached UE:

- round_robin: the attached UEs in turn (ordered by ue id), so each gets an equal share of the
  slots whatever its channel;
- proportional_fair: the UE with the largest instantaneous bits / average bits served (an
  exponential average over `pf_window_slots`). With the same channel statistics every UE still gets
  about an equal share of slots, but each is served near its fading peaks, so the cell carries
  more than round robin; a UE with a better mean channel gets more bits, not more slots.

The schedule is generated forward in chunks and never revised, and it does not depend on which
UEs have data (full-buffer: a slot granted to a UE with an empty buffer goes unused). That keeps it
causal: a message's delivery is fixed when it arrives, whatever arrives later, so the lock-step
and the real-time emulator get the same delays from the same calls. A UE joins (first message,
handover) from the first slot not yet scheduled.
"""

from __future__ import annotations

import numpy as np

from adamap.channel.fading import complex_normal, jakes_rho, rician_gain
from adamap.channel.grants import RadioState, slot_bits
from adamap.config import ChannelConfig

CHUNK_SLOTS = 64
MAX_IDLE_SLOTS = 2000


class SharedCell:
    """The schedule of one cell; `take` gives a UE its granted slots from a start slot."""

    def __init__(self, *, cell_id: int, config: ChannelConfig):
        if config.scheduler not in ("round_robin", "proportional_fair"):
            raise ValueError(f"unknown scheduler {config.scheduler!r} (round_robin or proportional_fair)")
        self.cell_id, self._config = cell_id, config
        self.ue_ids: list[int] = []
        self._sinr_db = np.empty(0)
        self._k_linear = np.empty(0)
        self._doppler_hz = np.empty(0)
        self._h = np.empty(0, complex)
        self._avg_bits = np.empty(0)
        self._rr_next = 0
        self.next_slot = 0
        self._pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.granted_slots: dict[int, int] = {}
        self.granted_bits: dict[int, float] = {}

    def attach(self, ue_id: int, radio: RadioState, *, rng: np.random.Generator) -> None:
        """Join the UE or refresh its large-scale radio state, for the slots not yet scheduled."""
        if ue_id in self.ue_ids:
            i = self.ue_ids.index(ue_id)
        else:
            i = int(np.searchsorted(self.ue_ids, ue_id))
            self.ue_ids.insert(i, ue_id)
            mean_bits = float(slot_bits(radio.sinr_db, config=self._config)) + 1.0
            self._sinr_db = np.insert(self._sinr_db, i, 0.0)
            self._k_linear = np.insert(self._k_linear, i, 0.0)
            self._doppler_hz = np.insert(self._doppler_hz, i, 0.0)
            self._h = np.insert(self._h, i, complex_normal(rng, 1)[0])
            self._avg_bits = np.insert(self._avg_bits, i, mean_bits)
            self._pending[ue_id] = (np.empty(0, np.int64), np.empty(0))
            if i < self._rr_next:
                self._rr_next += 1
        self._sinr_db[i], self._k_linear[i], self._doppler_hz[i] = radio.sinr_db, radio.k_linear, radio.doppler_hz

    def detach(self, ue_id: int) -> None:
        """Leave the cell (handover); its grants not yet used are dropped."""
        if ue_id not in self.ue_ids:
            return
        i = self.ue_ids.index(ue_id)
        self.ue_ids.pop(i)
        for name in ("_sinr_db", "_k_linear", "_doppler_hz", "_h", "_avg_bits"):
            setattr(self, name, np.delete(getattr(self, name), i))
        if i < self._rr_next:
            self._rr_next -= 1
        self._rr_next = self._rr_next % max(1, len(self.ue_ids))
        del self._pending[ue_id]

    def take(self, ue_id: int, *, start_slot: int, count: int, rng: np.random.Generator):
        """The UE's first `count` granted slots at or after `start_slot`, and their bits."""
        self._drop_before(ue_id, start_slot)
        if self.next_slot < start_slot:
            self._idle_until(start_slot, rng=rng)
        while len(self._pending[ue_id][0]) < count:
            self._schedule_chunk(rng)
        slots, bits = self._pending[ue_id]
        return slots[:count], bits[:count]

    def consume(self, ue_id: int, *, through_slot: int) -> None:
        """The UE used its grants up to `through_slot`; drop them."""
        self._drop_before(ue_id, through_slot + 1)

    def _drop_before(self, ue_id: int, slot: int) -> None:
        slots, bits = self._pending[ue_id]
        keep = slots >= slot
        self._pending[ue_id] = (slots[keep], bits[keep])

    def _idle_until(self, slot: int, *, rng: np.random.Generator) -> None:
        """Jump over a long idle gap (no UE asked for its slots), decorrelating the fading."""
        gap = slot - self.next_slot
        if gap <= MAX_IDLE_SLOTS:
            return
        rho = jakes_rho(doppler_hz=self._doppler_hz, dt_s=gap * self._config.slot_ms * 1e-3)
        fresh = complex_normal(rng, len(self.ue_ids))
        self._h = rho * self._h + np.sqrt(np.maximum(0.0, 1.0 - rho**2)) * fresh
        self.next_slot = slot

    def _schedule_chunk(self, rng: np.random.Generator) -> None:
        members = len(self.ue_ids)
        slot_s = self._config.slot_ms * 1e-3
        w = complex_normal(rng, (CHUNK_SLOTS, members))
        rho = jakes_rho(doppler_hz=self._doppler_hz, dt_s=slot_s)
        scale = np.sqrt(np.maximum(0.0, 1.0 - rho**2))
        h = np.empty((CHUNK_SLOTS, members), complex)
        state = self._h
        for j in range(CHUNK_SLOTS):
            state = rho * state + scale * w[j]
            h[j] = state
        self._h = state
        gain_db = 10.0 * np.log10(rician_gain(h, k_linear=self._k_linear))
        bits = slot_bits(self._sinr_db + gain_db, config=self._config)
        winners = self._winners(bits)
        slots = np.arange(self.next_slot, self.next_slot + CHUNK_SLOTS, dtype=np.int64)
        self.next_slot += CHUNK_SLOTS
        for i, ue_id in enumerate(self.ue_ids):
            mine = winners == i
            old_slots, old_bits = self._pending[ue_id]
            won_bits = bits[mine, i]
            self._pending[ue_id] = (np.concatenate([old_slots, slots[mine]]), np.concatenate([old_bits, won_bits]))
            self.granted_slots[ue_id] = self.granted_slots.get(ue_id, 0) + int(mine.sum())
            self.granted_bits[ue_id] = self.granted_bits.get(ue_id, 0.0) + float(won_bits.sum())

    def _winners(self, bits: np.ndarray) -> np.ndarray:
        """Index of the member each slot of the chunk goes to, shape (CHUNK_SLOTS,)."""
        members = bits.shape[1]
        if self._config.scheduler == "round_robin":
            winners = (self._rr_next + np.arange(CHUNK_SLOTS)) % members
            self._rr_next = int((self._rr_next + CHUNK_SLOTS) % members)
            return winners
        forget = 1.0 / self._config.pf_window_slots
        winners = np.empty(CHUNK_SLOTS, np.int64)
        avg = self._avg_bits
        for j in range(CHUNK_SLOTS):
            i = int(np.argmax(bits[j] / np.maximum(avg, 1e-12)))
            winners[j] = i
            avg *= 1.0 - forget
            avg[i] += forget * bits[j, i]
        self._avg_bits = avg
        return winners
