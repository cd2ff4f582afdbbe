"""A batch of messages on the air: slots until each payload is through, block errors and HARQ.

Every message takes slots from its slot source (see `grants`) in chunks, the first sized from
its mean rate, doubling until its bits are through or `MAX_TRANSMISSION_S` is spent. Each slot
is spoiled by a block error with probability `target_bler`; a spoiled slot carries nothing and
its retransmission (geometric number of HARQ round trips) can end the message later than its
last slot. Random draws come from each message's generator in the order a message-by-message
loop would make them (per chunk its slots' draws, then its block errors; then its
retransmissions), so a batch gives each message what it would get alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.config import ChannelConfig

MAX_TRANSMISSION_S = 10.0
"""A message still not through after this long on the air is lost (radio link failure)."""
MIN_CHUNK_SLOTS, MAX_FIRST_CHUNK_SLOTS, MAX_CHUNK_SLOTS = 8, 4096, 65536
SHORT_CHUNK_SLOTS = 256
"""First chunks up to this many slots go in one group (padding them costs less than a group)."""


@dataclass
class Transmitted:
    """What the air did to a batch of messages, arrays of shape (n,)."""

    last_slot: np.ndarray
    """The last slot the message used (int)."""
    clean_end_s: np.ndarray
    """End of the slot that would have finished the payload without block errors."""
    done_s: np.ndarray
    """When the last slot or the last retransmission is over."""
    lost: np.ndarray
    """Not through in time, or a block still wrong after max_harq retransmissions (bool)."""
    slots: np.ndarray
    """Slots used (int)."""


def first_chunk_slots(bits: np.ndarray, per_slot: np.ndarray) -> np.ndarray:
    """Slots of each message's first chunk: 1.3 x its slots at the mean rate, + 4 (256 if none)."""
    carries = per_slot > 0
    wanted = np.minimum(MAX_FIRST_CHUNK_SLOTS, np.maximum(MIN_CHUNK_SLOTS, 1.3 * bits / np.where(carries, per_slot, 1.0) + 4))
    return np.where(carries, wanted, 256).astype(np.int64)


def transmit(source, *, bits: np.ndarray, per_slot: np.ndarray, gens: list, config: ChannelConfig) -> Transmitted:
    """Send messages of `bits` (n,) through `source`; `per_slot` (n,) is each one's mean net bits per slot.

    Messages whose first chunk is longer than `SHORT_CHUNK_SLOTS` go in groups of similar length
    (the rows of a group are padded to its longest), which changes nothing but the cost.
    """
    n = len(bits)
    out = Transmitted(np.zeros(n, np.int64), np.zeros(n), np.zeros(n), np.zeros(n, bool), np.zeros(n, np.int64))
    count = first_chunk_slots(bits, per_slot)
    if count.max() <= SHORT_CHUNK_SLOTS:
        _transmit_rows(out, source, np.arange(n), count, bits=bits, gens=gens, config=config)
        return out
    group = np.where(count <= SHORT_CHUNK_SLOTS, 0, np.ceil(np.log2(np.maximum(count, 1))).astype(np.int64))
    for key in np.unique(group).tolist():
        rows = np.flatnonzero(group == key)
        _transmit_rows(out, source, rows, count[rows], bits=bits, gens=gens, config=config)
    return out


def _transmit_rows(out: Transmitted, source, pending: np.ndarray, count: np.ndarray, *, bits, gens, config) -> None:
    """`transmit` of the messages `pending`, first chunks of `count` slots."""
    max_slots = int(MAX_TRANSMISSION_S / (config.slot_ms * 1e-3))
    n = len(pending)
    caps, fails, taken = np.zeros((n, 0)), np.zeros((n, 0), bool), np.zeros(n, np.int64)
    while pending.size:
        new_caps = source.more(pending, count)
        new_fails = _block_errors(gens, pending, count, new_caps.shape[1], config.target_bler)
        caps, fails = _appended(caps, new_caps, taken, count), _appended(fails, new_fails, taken, count)
        taken = taken + count
        net = np.where(fails, 0.0, caps).cumsum(axis=1)
        wanted = bits[pending]
        through = (wanted == 0) | (net[np.arange(len(pending)), taken - 1] >= wanted)
        done = through | (taken >= max_slots)
        if done.all():  # (the common case: every message through in its first chunk)
            _finish(out, source, pending, caps=caps, fails=fails, net=net, through=through, taken=taken, bits=wanted,
                    gens=gens, config=config)
            return
        if done.any():
            _finish(out, source, pending[done], caps=caps[done], fails=fails[done], net=net[done], through=through[done],
                    taken=taken[done], bits=wanted[done], gens=gens, config=config)
        keep = ~done
        pending, caps, fails, taken = pending[keep], caps[keep], fails[keep], taken[keep]
        count = np.minimum(2 * count[keep], MAX_CHUNK_SLOTS)


def _block_errors(gens: list, rows: np.ndarray, counts: np.ndarray, width: int, bler: float) -> np.ndarray:
    """(len(rows), width): whether each slot of the chunk is spoiled (False after each count)."""
    uniform = np.ones((len(rows), width))
    for i, (row, count) in enumerate(zip(rows.tolist(), counts.tolist())):
        gens[row].random(out=uniform[i, :count])
    return uniform < bler


def _appended(old: np.ndarray, new: np.ndarray, taken: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Each row of `old` (its first `taken` entries) followed by the first `counts` of `new`."""
    if old.shape[1] == 0:
        return new
    joined = np.zeros((len(old), max(old.shape[1], int((taken + counts).max()))), old.dtype)
    joined[:, : old.shape[1]] = old
    rows, cols = np.nonzero(np.arange(new.shape[1])[None, :] < counts[:, None])
    joined[rows, taken[rows] + cols] = new[rows, cols]
    return joined


def _finish(out: Transmitted, source, rows, *, caps, fails, net, through, taken, bits, gens, config: ChannelConfig) -> None:
    """Fill `out` for the messages `rows` that are through or out of time."""
    slot_s, bler = config.slot_ms * 1e-3, config.target_bler
    last = np.where(through, (net < bits[:, None]).sum(axis=1), taken - 1)  # searchsorted on each row
    clean = np.minimum((caps.cumsum(axis=1) < bits[:, None]).sum(axis=1), last)
    last_slot = source.slot_of(rows, last)
    source.commit(rows, last)
    done_s = (last_slot + 1) * slot_s
    lost = ~through
    failed = fails & (np.arange(fails.shape[1])[None, :] <= last[:, None])
    per_row = failed.sum(axis=1)
    if per_row.any():  # (a draw of none takes nothing from the stream)
        at_row, at_grant = np.nonzero(failed)
        retx = np.concatenate([gens[row].geometric(1.0 - bler, k) for row, k in zip(rows.tolist(), per_row.tolist()) if k])
        np.maximum.at(done_s, at_row, (source.slot_of(rows[at_row], at_grant) + 1) * slot_s + retx * config.harq_rtt_ms * 1e-3)
        worst = np.zeros(len(rows), np.int64)
        np.maximum.at(worst, at_row, retx)
        lost |= worst > config.max_harq
    out.last_slot[rows], out.done_s[rows], out.lost[rows], out.slots[rows] = last_slot, done_s, lost, last + 1
    out.clean_end_s[rows] = (source.slot_of(rows, clean) + 1) * slot_s
