"""The channel model: a seeded, pure routing function from a message to its delivery time.

`ChannelModel.deliver` turns (UE, payload size, position, speed, time) into a `Delivery`:

    delay = access (scheduling request and grant, aligned to the slot grid)
          + queue (behind the same UE's earlier messages)
          + transmission (slots until the payload's bits are through, fading correlated
            within the message)
          + harq (slots lost to block errors and the wait for the last retransmission)
          + backhaul.

Randomness: unless a generator is passed, every UE draws from its own stream seeded by
(config.seed, ue_id) and every shared cell from its own, so in the dedicated mode a UE's delays do
not depend on the other UEs' calls or on their order. `deliver_batch` is exactly `deliver` applied
in list order (the shared schedule is causal, see `scheduler`), which is what makes lock-step
(one batch per frame) and real-time (message by message, or each burst as a batch) agree.

A batch of messages of distinct UEs in the dedicated mode is one set of numpy calls over the
UEs (positions, shadowing and LOS state, fast fading, SINR to bits, slots, HARQ; see `link`,
`grants`, `transmit`): only each UE's own random draws are made one UE at a time, in the order
a message-by-message loop makes them, so a batch and a loop give the same delays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from adamap.channel.fading import doppler_hz, gain_quantiles_db
from adamap.channel.grants import DedicatedSlots, RadioStates, SharedSlots, slot_bits
from adamap.channel.link import (
    LinkState,
    link_budget,
    link_budgets,
    mean_sinr_db,
    median_link_state,
    predicted_state,
    step_latents,
)
from adamap.channel.scheduler import SharedCell
from adamap.channel.transmit import MAX_TRANSMISSION_S, transmit
from adamap.channel.ues import UeTable
from adamap.config import ChannelConfig

__all__ = ["MAX_TRANSMISSION_S", "MODES", "ChannelModel", "Delivery", "Message", "validate"]
MODES = ("dedicated", "shared")


@dataclass(frozen=True)
class Message:
    """One uplink message handed to `deliver_batch`."""

    ue_id: int
    """The sending UE (vehicle id)."""
    size_bytes: int
    """Payload bytes on the air."""
    position_m: tuple[float, float]
    """UE position (x, y) in the world frame, metres."""
    speed_mps: float
    """UE speed, m/s (sets the Doppler)."""
    sent_s: float | None = None
    """When the message enters the UE's buffer; None = the batch's `now_s`."""


@dataclass(frozen=True)
class Delivery:
    """What the channel did to one message; the delay components add up to `delay_ms`."""

    ue_id: int
    """The sending UE."""
    deliver_at_s: float
    """When the message reaches the edge (when its loss is known, if lost)."""
    lost: bool
    """True when the message never arrives (HARQ exhausted, radio link failure, fault injection)."""
    delay_ms: float
    """deliver_at_s - sent time, milliseconds."""
    access_ms: float
    """Scheduling request, grant and alignment to the next slot."""
    queue_ms: float
    """Waiting for the same UE's earlier messages."""
    transmission_ms: float
    """First slot to the slot that would have finished the payload without block errors."""
    harq_ms: float
    """Extra time from block errors: slots they spoiled and the last retransmission's round trip."""
    backhaul_ms: float
    """Base station to edge."""
    sinr_db: float
    """Large-scale SINR (path loss, shadowing, noise over the bandwidth), dB."""
    rate_bps: float
    """Payload bits over transmission time: the rate this message got."""
    cell_id: int
    """Serving base station (index into ChannelConfig.bs_positions)."""
    los: bool
    """Line of sight to the serving base station."""
    slots: int
    """Slots the UE transmitted in for this message."""


_DELIVERY_FIELDS = tuple(field.name for field in fields(Delivery))


def _delivery(values) -> Delivery:
    """`Delivery(*values)` without the frozen dataclass's per-field __setattr__ (a batch makes many)."""
    delivery = object.__new__(Delivery)
    delivery.__dict__.update(zip(_DELIVERY_FIELDS, values))
    return delivery


@dataclass
class _Batch:
    """Messages of distinct UEs routed together, arrays of shape (n,)."""

    rows: np.ndarray
    """The UEs' rows in the UE table."""
    gens: list
    """The generator each message draws from."""
    sent_s: np.ndarray
    """When each message enters its UE's buffer."""
    size_bytes: np.ndarray
    """Payload bytes."""


class ChannelModel:
    """Per-UE channel state and the uplink delay of each message (see the module docstring)."""

    def __init__(self, config: ChannelConfig):
        validate(config)
        self.config = config
        self._slot_s = config.slot_ms * 1e-3
        self._k_los = 10.0 ** (config.rician_k_db / 10.0)
        self._max_slot_bits = float(slot_bits(np.inf, config=config))
        self._ues = UeTable(num_bs=len(config.bs_positions), seed=config.seed)
        self._cells: dict[int, SharedCell] = {}
        self._cell_rngs: dict[int, np.random.Generator] = {}

    def deliver(
        self, *, ue_id: int, size_bytes: int, position_m, speed_mps: float, now_s: float,
        rng: np.random.Generator | None = None,
    ) -> Delivery:
        """Route one message sent at `now_s`; `rng` (optional) replaces the UE's own stream."""
        return self.deliver_batch([Message(ue_id, size_bytes, position_m, speed_mps, now_s)], now_s, rng)[0]

    def deliver_batch(self, messages: list[Message], now_s: float, rng: np.random.Generator | None = None) -> list[Delivery]:
        """Route a frame's messages of all UEs, in list order; equal to calling `deliver` on each.

        Dedicated mode with the UEs' own streams routes the first message of every UE at once,
        then the second of those that sent two, and so on; a shared cell or a passed `rng` (one
        stream for all) routes them one at a time.
        """
        for m in messages:
            if m.ue_id < 0 or m.size_bytes < 0:
                raise ValueError(f"deliver: ue_id and size_bytes must be >= 0, got {m.ue_id}, {m.size_bytes}")
        delivered: list[Delivery | None] = [None] * len(messages)
        for group in self._groups(messages, one_at_a_time=self.config.mode == "shared" or rng is not None):
            for i, delivery in zip(group, self._deliver_group([messages[i] for i in group], now_s, rng)):
                delivered[i] = delivery
        return delivered

    def attach(self, *, ue_id: int, position_m, speed_mps: float = 0.0, rng: np.random.Generator | None = None) -> int:
        """Make the UE known at `position_m` before it sends; returns its serving cell.

        In a shared cell a UE takes part in the schedule from the first slot not yet scheduled
        after it is attached; attach the fleet's UEs when they appear (before their first message)
        so that the first frame is not scheduled among the few UEs that happened to send first.
        Lock-step and real-time agree when both attach the same UEs in the same order.
        """
        rows, new = self._ues.rows([ue_id])
        gens = [rng] if rng is not None else [self._ues.gens[rows[0]]]
        cell_ids, _, radio = self._update(rows, new, np.array([position_m], dtype=float), np.array([speed_mps], dtype=float), gens)
        if self.config.mode == "shared":
            self._join(ue_id, int(rows[0]), int(cell_ids[0]), radio.one(0), rng)
        else:
            self._ues.cell_id[rows] = cell_ids
        return int(cell_ids[0])

    def link_estimate(self, ue_id: int, position_m, now_s: float | None = None) -> tuple[float, float]:
        """(rate_bps, sinr_db) expected at `position_m`, changing no state.

        The SINR uses the conditional mean of the UE's shadowing and LOS latents at the new
        position (the median channel for a UE never seen); the rate is the expectation over fast
        fading, less the share of slots lost to block errors and, in a shared cell, divided among
        its UEs. `now_s` is accepted for symmetry with `deliver`: fast fading decorrelates within
        milliseconds, so the estimate does not depend on time.
        """
        row = self._ues.row_of.get(ue_id)
        num_bs = len(self.config.bs_positions)
        if row is None:
            link = median_link_state(position_m=position_m, num_bs=num_bs)
        else:
            link = LinkState(tuple(self._ues.position_m[row].tolist()), self._ues.latents[row].copy())
        budget = link_budget(predicted_state(link, position_m=position_m, config=self.config), config=self.config)
        sinr = float(mean_sinr_db(budget.rx_power_dbm, bandwidth_hz=self.config.bandwidth_hz, config=self.config))
        k_linear = self._k_los if budget.los else 0.0
        bits = float(np.mean(slot_bits(sinr + gain_quantiles_db(k_linear), config=self.config)))
        rate = bits / self._slot_s * (1.0 - self.config.target_bler)
        if self.config.mode == "shared":
            cell = self._cells.get(budget.cell_id)
            members = set(cell.ue_ids) if cell is not None else set()
            rate /= len(members | {ue_id})
        return rate, sinr

    def min_delay_ms(self, size_bytes: int) -> float:
        """A lower bound of the delay of any message of `size_bytes`: access, its slots at the
        top spectral efficiency (at least one), backhaul; no queueing, no HARQ."""
        cfg = self.config
        slots = max(1, math.ceil(size_bytes * 8 / self._max_slot_bits))
        return cfg.access_delay_ms + slots * cfg.slot_ms + cfg.backhaul_delay_ms

    def cell(self, cell_id: int) -> SharedCell | None:
        """The shared cell's scheduler state (shared mode), for inspection."""
        return self._cells.get(cell_id)

    @staticmethod
    def _groups(messages: list[Message], *, one_at_a_time: bool) -> list[list[int]]:
        """Indices of `messages` in groups of distinct UEs: the k-th message of each UE in group k."""
        if one_at_a_time:
            return [[i] for i in range(len(messages))]
        groups: list[list[int]] = []
        seen: dict[int, int] = {}
        for i, m in enumerate(messages):
            k = seen.get(m.ue_id, 0)
            seen[m.ue_id] = k + 1
            if k == len(groups):
                groups.append([])
            groups[k].append(i)
        return groups

    def _deliver_group(self, messages: list[Message], now_s: float, rng) -> list[Delivery]:
        """Route messages of distinct UEs at once."""
        cfg, slot_s = self.config, self._slot_s
        rows, new = self._ues.rows([m.ue_id for m in messages])
        gens = [rng] * len(rows) if rng is not None else [self._ues.gens[row] for row in rows.tolist()]
        batch = _Batch(rows, gens, np.array([now_s if m.sent_s is None else m.sent_s for m in messages], dtype=float),
                       np.array([m.size_bytes for m in messages], np.int64))
        positions = np.array([m.position_m for m in messages], dtype=float).reshape(len(messages), 2)
        cell_ids, los, radio = self._update(rows, new, positions, np.array([m.speed_mps for m in messages], dtype=float), gens)
        ready_slot = np.ceil((batch.sent_s + cfg.access_delay_ms * 1e-3) / slot_s - 1e-9).astype(np.int64)
        start_slot = np.maximum(ready_slot, self._ues.busy_until_slot[rows])
        source = self._slot_source(messages, batch, cell_ids, radio, start_slot, rng)
        bits = batch.size_bytes * 8
        air = transmit(source, bits=bits, per_slot=slot_bits(radio.sinr_db, config=cfg) * (1.0 - cfg.target_bler),
                       gens=gens, config=cfg)
        if isinstance(source, DedicatedSlots):
            self._ues.h[rows], self._ues.h_slot[rows], self._ues.faded[rows] = source.h_end, source.slot_end, True
        self._ues.busy_until_slot[rows] = air.last_slot + 1
        lost = air.lost
        if cfg.loss_rate > 0:
            lost = np.array([was or gen.random() < cfg.loss_rate for was, gen in zip(lost.tolist(), gens)], bool)
        deliver_at_s = air.done_s + cfg.backhaul_delay_ms * 1e-3
        tx_s = air.clean_end_s - start_slot * slot_s
        rate_bps = np.where(tx_s > 0, bits / np.where(tx_s > 0, tx_s, 1.0), np.inf)
        columns = (
            [m.ue_id for m in messages], deliver_at_s.tolist(), lost.tolist(), ((deliver_at_s - batch.sent_s) * 1e3).tolist(),
            ((ready_slot * slot_s - batch.sent_s) * 1e3).tolist(), ((start_slot - ready_slot) * cfg.slot_ms).tolist(),
            (tx_s * 1e3).tolist(), ((air.done_s - air.clean_end_s) * 1e3).tolist(), [cfg.backhaul_delay_ms] * len(rows),
            radio.sinr_db.tolist(), rate_bps.tolist(), cell_ids.tolist(), los.tolist(), air.slots.tolist(),
        )
        return [_delivery(values) for values in zip(*columns)]

    def _update(self, rows: np.ndarray, new: np.ndarray, position_m: np.ndarray, speed_mps: np.ndarray, gens: list):
        """Move the UEs (rows distinct) and return their serving cells, LOS states and radio states."""
        ues, cfg = self._ues, self.config
        normals = np.empty((len(rows), *ues.latents.shape[1:]))
        for i, gen in enumerate(gens):
            gen.standard_normal(out=normals[i])  # 3 x num_bs normals, one draw (new UE or moved)
        old = ues.position_m[rows]
        moved_m = np.hypot(position_m[:, 0] - old[:, 0], position_m[:, 1] - old[:, 1])
        stepped = step_latents(ues.latents[rows], moved_m=moved_m, normals=normals, config=cfg)
        latents = np.where(new[:, None, None], normals, stepped)
        ues.latents[rows], ues.position_m[rows] = latents, position_m
        budget = link_budgets(position_m, latents, config=cfg)
        speed = np.maximum(speed_mps, cfg.environment_speed_mps)
        radio = RadioStates(
            sinr_db=mean_sinr_db(budget.rx_power_dbm, bandwidth_hz=cfg.bandwidth_hz, config=cfg),
            k_linear=np.where(budget.los, self._k_los, 0.0),
            doppler_hz=doppler_hz(speed_mps=speed, carrier_hz=cfg.carrier_hz),
        )
        return budget.cell_id, budget.los, radio

    def _slot_source(self, messages, batch: _Batch, cell_ids, radio: RadioStates, start_slot, rng):
        ues = self._ues
        if self.config.mode == "dedicated":
            ues.cell_id[batch.rows] = cell_ids
            return DedicatedSlots(h_prev=ues.h[batch.rows], slot_prev=ues.h_slot[batch.rows], faded=ues.faded[batch.rows],
                                  radio=radio, start_slot=start_slot, gens=batch.gens, config=self.config)
        ue_id, row = messages[0].ue_id, int(batch.rows[0])  # a shared cell routes one message at a time
        cell, cell_rng = self._join(ue_id, row, int(cell_ids[0]), radio.one(0), rng)
        return SharedSlots(cell, ue_id=ue_id, start_slot=int(start_slot[0]), rng=cell_rng)

    def _join(self, ue_id: int, row: int, cell_id: int, radio, rng):
        """Attach the UE to its shared cell (handing over from the old one); the cell and its rng."""
        old = int(self._ues.cell_id[row])
        if old != cell_id and old in self._cells:
            self._cells[old].detach(ue_id)
        self._ues.cell_id[row] = cell_id
        cell_rng = rng if rng is not None else self._cell_rng(cell_id)
        cell = self._cells.setdefault(cell_id, SharedCell(cell_id=cell_id, config=self.config))
        cell.attach(ue_id, radio, rng=cell_rng)
        return cell, cell_rng

    def _cell_rng(self, cell_id: int) -> np.random.Generator:
        if cell_id not in self._cell_rngs:
            self._cell_rngs[cell_id] = np.random.default_rng([self.config.seed, 2, cell_id])
        return self._cell_rngs[cell_id]


def validate(config: ChannelConfig) -> None:
    """Refuse values the model cannot run with, naming the field."""
    checks = [
        (config.mode in MODES, f"mode must be one of {MODES}, got {config.mode!r}"),
        (config.scheduler in ("round_robin", "proportional_fair"), f"scheduler must be round_robin or proportional_fair, got {config.scheduler!r}"),
        (config.spectral_efficiency in ("cqi", "shannon"), f"spectral_efficiency must be cqi or shannon, got {config.spectral_efficiency!r}"),
        (config.bandwidth_hz > 0, "bandwidth_hz must be > 0"),
        (config.slot_ms > 0, "slot_ms must be > 0"),
        (0.0 <= config.target_bler < 1.0, "target_bler must be in [0, 1)"),
        (0.0 <= config.loss_rate <= 1.0, "loss_rate must be in [0, 1]"),
        (len(config.bs_positions) >= 1, "bs_positions needs at least one base station"),
        (config.max_harq >= 0, "max_harq must be >= 0"),
        (config.pf_window_slots >= 1, "pf_window_slots must be >= 1"),
        (0 <= config.realtime_priority <= 99, f"realtime_priority must be 0 (off) to 99, got {config.realtime_priority}"),
        (min(config.los_corr_m, config.sf_corr_los_m, config.sf_corr_nlos_m) > 0, "correlation distances must be > 0"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(f"ChannelConfig: {message}")
