"""The channel model's per-UE state, one row per UE in arrays, so a frame's UEs update at once."""

from __future__ import annotations

import numpy as np

from adamap.channel.link import LATENTS


class UeTable:
    """Per-UE state; rows in order of first appearance (a UE keeps its row)."""

    def __init__(self, *, num_bs: int, seed: int):
        self._num_bs, self._seed = num_bs, seed
        self.row_of: dict[int, int] = {}
        self.gens: list[np.random.Generator] = []
        """Each UE's own random stream, seeded by (seed, 1, ue_id)."""
        self.position_m = np.zeros((0, 2))
        """(N, 2) last position, metres."""
        self.latents = np.zeros((0, LATENTS, num_bs))
        """(N, 3, num_bs) LOS-state latent, LOS and NLOS shadowing (see `link`)."""
        self.h = np.zeros(0, complex)
        """(N,) last fast-fading sample on the UE's own band (dedicated mode)."""
        self.h_slot = np.zeros(0, np.int64)
        """(N,) the slot of `h`."""
        self.faded = np.zeros(0, bool)
        """(N,) whether `h` is set (the UE sent before, dedicated mode)."""
        self.busy_until_slot = np.zeros(0, np.int64)
        """(N,) first slot after the UE's last message."""
        self.cell_id = np.zeros(0, np.int64)
        """(N,) serving cell, -1 before the first message."""

    def rows(self, ue_ids: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """(rows, new): the UEs' rows, adding the UEs never seen (new True), shape (n,)."""
        new = [ue_id not in self.row_of for ue_id in ue_ids]
        added = [ue_id for ue_id, is_new in zip(ue_ids, new) if is_new]
        if added:
            self._add(list(dict.fromkeys(added)))
        return np.array([self.row_of[ue_id] for ue_id in ue_ids], np.int64), np.array(new, bool)

    def _add(self, ue_ids: list[int]) -> None:
        k = len(ue_ids)
        for ue_id in ue_ids:
            self.row_of[ue_id] = len(self.gens)
            self.gens.append(np.random.default_rng([self._seed, 1, ue_id]))
        self.position_m = np.concatenate([self.position_m, np.zeros((k, 2))])
        self.latents = np.concatenate([self.latents, np.zeros((k, LATENTS, self._num_bs))])
        self.h = np.concatenate([self.h, np.zeros(k, complex)])
        self.h_slot = np.concatenate([self.h_slot, np.zeros(k, np.int64)])
        self.faded = np.concatenate([self.faded, np.zeros(k, bool)])
        self.busy_until_slot = np.concatenate([self.busy_until_slot, np.zeros(k, np.int64)])
        self.cell_id = np.concatenate([self.cell_id, np.full(k, -1, np.int64)])
