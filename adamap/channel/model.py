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
(one batch per frame) and real-time (message by message in the same order) agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adamap.channel.fading import doppler_hz, gain_quantiles_db
from adamap.channel.grants import DedicatedGrants, FadingState, RadioState, slot_bits
from adamap.channel.link import (
    LinkState,
    link_budget,
    mean_sinr_db,
    median_link_state,
    moved_state,
    new_link_state,
    predicted_state,
)
from adamap.channel.scheduler import SharedCell
from adamap.config import ChannelConfig

MAX_TRANSMISSION_S = 10.0
"""A message still not through after this long on the air is lost (radio link failure)."""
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


@dataclass
class _UeState:
    link: LinkState
    fading: FadingState
    busy_until_slot: int
    cell_id: int


class _SharedGrants:
    """A message's view of its cell's schedule from `start_slot` (the grant interface of `grants`)."""

    def __init__(self, cell: SharedCell, *, ue_id: int, start_slot: int, rng):
        self._cell, self._ue_id, self._start, self._rng = cell, ue_id, start_slot, rng
        self._slots = np.empty(0, np.int64)

    def more(self, count: int) -> np.ndarray:
        taken = len(self._slots)
        self._slots, bits = self._cell.take(self._ue_id, start_slot=self._start, count=taken + count, rng=self._rng)
        return bits[taken:]

    def slot_of(self, index):
        return self._slots[index]

    def commit(self, last: int) -> None:
        self._cell.consume(self._ue_id, through_slot=int(self._slots[last]))


class ChannelModel:
    """Per-UE channel state and the uplink delay of each message (see the module docstring)."""

    def __init__(self, config: ChannelConfig):
        validate(config)
        self.config = config
        self._slot_s = config.slot_ms * 1e-3
        self._k_los = 10.0 ** (config.rician_k_db / 10.0)
        self._ues: dict[int, _UeState] = {}
        self._ue_rngs: dict[int, np.random.Generator] = {}
        self._cells: dict[int, SharedCell] = {}
        self._cell_rngs: dict[int, np.random.Generator] = {}

    def deliver(
        self, *, ue_id: int, size_bytes: int, position_m, speed_mps: float, now_s: float,
        rng: np.random.Generator | None = None,
    ) -> Delivery:
        """Route one message sent at `now_s`; `rng` (optional) replaces the UE's own stream."""
        if ue_id < 0 or size_bytes < 0:
            raise ValueError(f"deliver: ue_id and size_bytes must be >= 0, got {ue_id}, {size_bytes}")
        gen = rng if rng is not None else self._ue_rng(ue_id)
        ue, budget, radio = self._update(ue_id, position_m, speed_mps, gen)
        ready_slot = math.ceil((now_s + self.config.access_delay_ms * 1e-3) / self._slot_s - 1e-9)
        start_slot = max(ready_slot, ue.busy_until_slot)
        grants = self._grants(ue_id, ue, budget.cell_id, radio, start_slot, rng, gen)
        last_slot, clean_end_s, done_s, lost, slots = self._transmit(grants, size_bytes * 8, radio, gen)
        ue.busy_until_slot = last_slot + 1
        lost = lost or (self.config.loss_rate > 0 and gen.random() < self.config.loss_rate)
        backhaul_s = self.config.backhaul_delay_ms * 1e-3
        deliver_at_s = done_s + backhaul_s
        tx_s = clean_end_s - start_slot * self._slot_s
        return Delivery(
            ue_id=ue_id, deliver_at_s=deliver_at_s, lost=bool(lost), delay_ms=(deliver_at_s - now_s) * 1e3,
            access_ms=(ready_slot * self._slot_s - now_s) * 1e3, queue_ms=(start_slot - ready_slot) * self.config.slot_ms,
            transmission_ms=tx_s * 1e3, harq_ms=(done_s - clean_end_s) * 1e3,
            backhaul_ms=self.config.backhaul_delay_ms, sinr_db=float(radio.sinr_db),
            rate_bps=size_bytes * 8 / tx_s if tx_s > 0 else math.inf,
            cell_id=budget.cell_id, los=budget.los, slots=slots,
        )

    def attach(self, *, ue_id: int, position_m, speed_mps: float = 0.0, rng: np.random.Generator | None = None) -> int:
        """Make the UE known at `position_m` before it sends; returns its serving cell.

        In a shared cell a UE takes part in the schedule from the first slot not yet scheduled
        after it is attached; attach the fleet's UEs when they appear (before their first message)
        so that the first frame is not scheduled among the few UEs that happened to send first.
        Lock-step and real-time agree when both attach the same UEs in the same order.
        """
        gen = rng if rng is not None else self._ue_rng(ue_id)
        ue, budget, radio = self._update(ue_id, position_m, speed_mps, gen)
        if self.config.mode == "shared":
            self._join(ue_id, ue, budget.cell_id, radio, rng)
        else:
            ue.cell_id = budget.cell_id
        return budget.cell_id

    def deliver_batch(self, messages: list[Message], now_s: float, rng: np.random.Generator | None = None) -> list[Delivery]:
        """Route a frame's messages of all UEs, in list order; equal to calling `deliver` on each."""
        return [
            self.deliver(
                ue_id=m.ue_id, size_bytes=m.size_bytes, position_m=m.position_m, speed_mps=m.speed_mps,
                now_s=now_s if m.sent_s is None else m.sent_s, rng=rng,
            )
            for m in messages
        ]

    def link_estimate(self, ue_id: int, position_m, now_s: float | None = None) -> tuple[float, float]:
        """(rate_bps, sinr_db) expected at `position_m`, changing no state.

        The SINR uses the conditional mean of the UE's shadowing and LOS latents at the new
        position (the median channel for a UE never seen); the rate is the expectation over fast
        fading, less the share of slots lost to block errors and, in a shared cell, divided among
        its UEs. `now_s` is accepted for symmetry with `deliver`: fast fading decorrelates within
        milliseconds, so the estimate does not depend on time.
        """
        state = self._ues.get(ue_id)
        num_bs = len(self.config.bs_positions)
        link = median_link_state(position_m=position_m, num_bs=num_bs) if state is None else state.link
        budget = link_budget(predicted_state(link, position_m=position_m, config=self.config), config=self.config)
        sinr = mean_sinr_db(budget, bandwidth_hz=self.config.bandwidth_hz, config=self.config)
        k_linear = 10.0 ** (self.config.rician_k_db / 10.0) if budget.los else 0.0
        bits = float(np.mean(slot_bits(sinr + gain_quantiles_db(k_linear), config=self.config)))
        rate = bits / self._slot_s * (1.0 - self.config.target_bler)
        if self.config.mode == "shared":
            cell = self._cells.get(budget.cell_id)
            members = set(cell.ue_ids) if cell is not None else set()
            rate /= len(members | {ue_id})
        return rate, sinr

    def cell(self, cell_id: int) -> SharedCell | None:
        """The shared cell's scheduler state (shared mode), for inspection."""
        return self._cells.get(cell_id)

    def _ue_rng(self, ue_id: int) -> np.random.Generator:
        if ue_id not in self._ue_rngs:
            self._ue_rngs[ue_id] = np.random.default_rng([self.config.seed, 1, ue_id])
        return self._ue_rngs[ue_id]

    def _update(self, ue_id: int, position_m, speed_mps: float, gen):
        """Move the UE and return its state, large-scale link and radio state."""
        ue = self._moved(ue_id, position_m, gen)
        budget = link_budget(ue.link, config=self.config)
        speed = max(speed_mps, self.config.environment_speed_mps)
        radio = RadioState(
            sinr_db=mean_sinr_db(budget, bandwidth_hz=self.config.bandwidth_hz, config=self.config),
            k_linear=self._k_los if budget.los else 0.0,
            doppler_hz=doppler_hz(speed_mps=speed, carrier_hz=self.config.carrier_hz),
        )
        return ue, budget, radio

    def _moved(self, ue_id: int, position_m, gen) -> _UeState:
        ue = self._ues.get(ue_id)
        num_bs = len(self.config.bs_positions)
        if ue is None:
            ue = _UeState(new_link_state(position_m=position_m, num_bs=num_bs, rng=gen), FadingState(), 0, -1)
            self._ues[ue_id] = ue
        else:
            ue.link = moved_state(ue.link, position_m=position_m, config=self.config, rng=gen)
        return ue

    def _grants(self, ue_id, ue: _UeState, cell_id: int, radio: RadioState, start_slot: int, rng, gen):
        if self.config.mode == "dedicated":
            ue.cell_id = cell_id
            return DedicatedGrants(fading=ue.fading, radio=radio, start_slot=start_slot, config=self.config, rng=gen)
        cell, cell_rng = self._join(ue_id, ue, cell_id, radio, rng)
        return _SharedGrants(cell, ue_id=ue_id, start_slot=start_slot, rng=cell_rng)

    def _join(self, ue_id, ue: _UeState, cell_id: int, radio: RadioState, rng):
        """Attach the UE to its shared cell (handing over from the old one); the cell and its rng."""
        if ue.cell_id != cell_id and ue.cell_id in self._cells:
            self._cells[ue.cell_id].detach(ue_id)
        ue.cell_id = cell_id
        cell_rng = rng if rng is not None else self._cell_rng(cell_id)
        cell = self._cells.setdefault(cell_id, SharedCell(cell_id=cell_id, config=self.config))
        cell.attach(ue_id, radio, rng=cell_rng)
        return cell, cell_rng

    def _cell_rng(self, cell_id: int) -> np.random.Generator:
        if cell_id not in self._cell_rngs:
            self._cell_rngs[cell_id] = np.random.default_rng([self.config.seed, 2, cell_id])
        return self._cell_rngs[cell_id]

    def _transmit(self, grants, bits: int, radio: RadioState, gen) -> tuple[int, float, float, bool, int]:
        """Take slots until `bits` are through; block errors cost their slot and a HARQ round trip.

        Returns (last slot, end of the error-free transmission s, done s, lost, slots used).
        """
        cfg, slot_s = self.config, self._slot_s
        per_slot = float(slot_bits(radio.sinr_db, config=cfg)) * (1.0 - cfg.target_bler)
        count = int(min(4096, max(8, 1.3 * bits / per_slot + 4))) if per_slot > 0 else 256
        cap_chunks, fail_chunks = [], []
        taken, max_slots = 0, int(MAX_TRANSMISSION_S / slot_s)
        while True:
            cap_chunks.append(grants.more(count))
            fail_chunks.append(gen.random(count) < cfg.target_bler)
            taken += count
            caps = cap_chunks[0] if len(cap_chunks) == 1 else np.concatenate(cap_chunks)
            fails = fail_chunks[0] if len(fail_chunks) == 1 else np.concatenate(fail_chunks)
            net = np.where(fails, 0.0, caps).cumsum()
            through = bits == 0 or net[-1] >= bits
            if through or taken >= max_slots:
                break
            count = min(2 * count, 65536)
        last = int(net.searchsorted(bits)) if through else len(net) - 1
        clean = min(int(caps.cumsum().searchsorted(bits)), last)
        last_slot = int(grants.slot_of(last))
        grants.commit(last)
        done_s = (last_slot + 1) * slot_s
        lost = not through
        failed = fails[: last + 1].nonzero()[0]
        if failed.size:  # (a draw of none takes nothing from the stream)
            retx = gen.geometric(1.0 - cfg.target_bler, failed.size)
            done_s = max(done_s, float(((grants.slot_of(failed) + 1) * slot_s + retx * cfg.harq_rtt_ms * 1e-3).max()))
            lost = lost or int(retx.max()) > cfg.max_harq
        return last_slot, (int(grants.slot_of(clean)) + 1) * slot_s, done_s, bool(lost), last + 1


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
        (min(config.los_corr_m, config.sf_corr_los_m, config.sf_corr_nlos_m) > 0, "correlation distances must be > 0"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(f"ChannelConfig: {message}")
