"""The vehicle-agent process: hosts one or more CAVs.

Ports:
    subscribes  adamap/clock                         Tick
                adamap/map/updates                   MapUpdate (into the agent's local map)
                adamap/cell/*/downlink/map/updates   DeliveredMapUpdate instead, with [channel] downlink
                adamap/presence/edge/0 (liveliness)  whether an edge is up
                adamap/presence/emulator (liveliness)  whether the channel emulator came up again
    puts        adamap/vehicle/{vid}/descriptors     VehicleReport, per hosted vehicle per frame
                adamap/clock/done/{agent}            FrameDone (lock-step)
    queries     adamap/cell/0/map/snapshot           MapUpdate snapshot, when it joins late
    tokens      adamap/presence/vehicle/{vid}        one per hosted vehicle

Per tick, each hosted vehicle in turn: sense, localize, transform, decide (control plane against
the local map), encode, publish; its compute is measured on its own (thread CPU time, one thread).
Once every hosted vehicle's report is out, the detectors of the tracking frames run (the hybrid
localizer's correction, off the latency path).
In lock-step the agent first waits (bounded) for the map update of the previous frame, so every
vehicle decides on the same map, but only while an edge is up: with the edge gone the vehicles
go on deciding on the map they hold, and when an edge comes back they ask it for a snapshot. In
both clocks the agent takes the newest of the ticks waiting (each one decoded, so a malformed
tick is refused even when a newer one makes it moot), so an agent that fell behind skips the
frames it missed instead of working through stale ones; map updates are a FIFO (every delta
counts). With `[channel] downlink` the updates come through the emulated downlink: in lock-step
the agent waits for the previous frame's update to arrive and applies what the downlink has
delivered by the tick's sensing time (`DeliveredUpdates`).
"""

from __future__ import annotations

import collections
import gc
import heapq
import itertools
import logging
import time
from typing import NamedTuple

from adamap import keys
from adamap.mapping.local_map import LocalMap
from adamap.records import JsonLines
from adamap.refusals import Refusals
from adamap.schema import DeliveredMapUpdate, FrameDone, MapUpdate, Tick

log = logging.getLogger(__name__)

PORTS = {
    "subscribes": {keys.clock(): "Tick", keys.map_updates(): "MapUpdate", keys.all_delivered_map_updates(): "DeliveredMapUpdate",
                   keys.edge_presence(0): "liveliness", keys.emulator_presence(): "liveliness"},
    "puts": {keys.vehicle_descriptors("{vid}"): "VehicleReport", keys.frame_done("{agent}"): "FrameDone"},
    "queries": {keys.map_snapshot(0): "MapUpdate"},
}


def apply_updates(inbox, local_map: LocalMap, refusals: Refusals) -> int:
    """Apply every waiting map update; the newest frame seen (-1 if none)."""
    newest = -1
    for item in inbox.drain():
        update = refusals.decode(MapUpdate, item.key, item.payload)
        if update is not None:
            local_map.apply(update)
            newest = max(newest, update.frame)
    return newest


class _Sample(NamedTuple):
    key: str
    payload: bytes


class DeliveredUpdates:
    """The edge's map updates as the emulated downlink delivers them (`[channel] downlink`), drained
    as the updates' own inbox is: each `DeliveredMapUpdate` unwrapped to its MapUpdate sample, once
    (every cell's copy comes; the first counts), lost broadcasts left out.

    In real time the emulator held each until it was through: it is out on arrival. In lock-step
    the emulator forwards at once and an update is out once the frame being decided was sensed at
    or after its `ready_ns` (`now_ns`, set by the loop); `newest_arrived` is the newest frame that
    came, ready or not, which is what the loop waits for.
    """

    def __init__(self, inbox, refusals: Refusals, *, lockstep: bool):
        self._inbox, self._refusals, self._lockstep = inbox, refusals, lockstep
        self._waiting: list[tuple[int, int, _Sample]] = []
        """A heap of the updates not out yet: (ready_ns, arrival order, sample)."""
        self._order = itertools.count()
        self._seen: collections.deque[tuple[int, int]] = collections.deque(maxlen=64)
        """The latest updates taken, (frame, hash of the bytes): another cell's copy of one is left out."""
        self.now_ns = 0
        """Lock-step: the sensing stamp of the frame being decided."""
        self.newest_arrived = -1

    def _take(self, items) -> None:
        for item in items:
            message = self._refusals.decode(DeliveredMapUpdate, item.key, item.payload)
            if message is None:
                continue
            self.newest_arrived = max(self.newest_arrived, message.frame)
            copy = (message.frame, hash(message.update))
            if message.lost or copy in self._seen:
                continue
            self._seen.append(copy)
            ready_ns = message.ready_ns if self._lockstep else 0
            heapq.heappush(self._waiting, (ready_ns, next(self._order), _Sample(keys.map_updates(), message.update)))

    def drain(self) -> list[_Sample]:
        """The updates out now, in the order they became ready."""
        self._take(self._inbox.drain())
        out = []
        while self._waiting and self._waiting[0][0] <= self.now_ns:
            out.append(heapq.heappop(self._waiting)[2])
        return out

    def wait_for(self, frame: int, timeout_s: float) -> bool:
        """Wait until an update of `frame` or later arrived; whether one did."""
        deadline = time.monotonic() + timeout_s
        while self.newest_arrived < frame:
            item = self._inbox.get(timeout_s=max(0.0, deadline - time.monotonic()))
            if item is None:
                return False
            self._take([item])
        return True


def catch_up(bus, local_map: LocalMap, refusals: Refusals, *, cell_id: int = 0) -> int:
    """Ask the edge for a snapshot (a late joiner); the frame of the one applied, -1 if none.

    The snapshot stands for every update up to its frame, so the caller counts them as had
    (an update lost while the network was down is then not waited for)."""
    for payload in bus.query(keys.map_snapshot(cell_id), timeout_s=2.0):
        update = refusals.decode(MapUpdate, keys.map_snapshot(cell_id), payload)
        if update is not None:
            local_map.apply(update)
            return update.frame
    return -1


def run(bus, runtimes: dict, *, agent: str, clock: str, local_map: LocalMap, refusals: Refusals,
        diagnostics: JsonLines | None = None, map_wait_s: float = 5.0, downlink: bool = False) -> int:
    """Serve ticks until a stop tick; returns the number of frames processed. `downlink`: the map
    updates come through the emulated downlink (`DeliveredUpdates`)."""
    ticks = bus.subscribe(keys.clock())
    delivered = None
    if downlink:
        delivered = DeliveredUpdates(bus.subscribe(keys.all_delivered_map_updates()), refusals, lockstep=clock == "lockstep")
    updates = delivered if delivered is not None else bus.subscribe(keys.map_updates())
    edge = PresenceWatch(bus.watch_presence(keys.edge_presence(0)))
    emulator = PresenceWatch(bus.watch_presence(keys.emulator_presence()))
    for runtime in runtimes.values():
        runtime.warm_up()
    catch_up(bus, local_map, refusals)  # before the tokens: the clock starts once every vehicle is up
    gc.collect()
    gc.freeze()  # the replayed scans, weights and scenes: full collections no longer walk them (pauses of 100 ms and more)
    newest_update = -1  # an edge answers with a snapshot of frame 0 before any frame is done: no frame counts as had
    for vehicle_id in runtimes:
        bus.declare_token(keys.vehicle_presence(vehicle_id))
    frames, skipped, edge_back = 0, 0, False
    deferred: list = []  # real time: reconstruction scoring waits for the end (it is not the vehicle's work)
    while True:
        item = ticks.get(timeout_s=1.0)
        if edge.poll():
            log.info("%s: an edge came up; asking it for a snapshot", agent)
            newest_update = max(newest_update, catch_up(bus, local_map, refusals))
            edge_back = True
            _resend_poses(runtimes)
        if emulator.poll():
            log.info("%s: a channel emulator came up; the next reports carry the poses", agent)
            _resend_poses(runtimes)
        newest_update = max(newest_update, apply_updates(updates, local_map, refusals), delivered.newest_arrived if delivered is not None else -1)
        if item is None:
            continue
        tick, stale = newest_tick([item, *ticks.drain()], refusals)
        if tick is None:
            continue
        if tick.stop:
            break
        if stale:
            skipped += stale
            log.warning("%s fell behind: %d ticks skipped so far; now at frame %d", agent, skipped, tick.frame)
        if edge_back:  # an edge that just came up has no update of the frames before this tick to wait for
            newest_update, edge_back = max(newest_update, tick.frame - 1), False
        if clock == "lockstep" and newest_update >= tick.frame:
            log.warning("%s skips frame %d: its map update is already out (this agent was stalled)", agent, tick.frame)
            continue
        if delivered is not None and clock == "lockstep":  # the updates through the downlink by this frame's sensing time
            delivered.now_ns = tick.stamp_ns
            if tick.frame > 0 and edge.live and not delivered.wait_for(tick.frame - 1, map_wait_s):
                log.warning("no map update of frame %d within %.1f s", tick.frame - 1, map_wait_s)
            apply_updates(updates, local_map, refusals)
            newest_update = max(newest_update, delivered.newest_arrived)
        elif clock == "lockstep" and tick.frame > 0 and edge.live:
            newest_update = _wait_for_update(updates, local_map, refusals, newest_update, tick.frame - 1, map_wait_s)
        rows = []
        for vehicle_id, runtime in runtimes.items():
            if tick.frame >= runtime.num_frames:
                continue
            report, diagnostic = runtime.step(tick.frame, stamp_ns=tick.stamp_ns, local_map=local_map, finish=False)
            payload = report.encode()
            bus.put(keys.vehicle_descriptors(vehicle_id), payload)
            rows.append((runtime, {**diagnostic, "size_bytes": len(payload)}))
        for runtime, row in rows:  # every report is out: the tracking frames' detectors run now
            row["parts_ms"].update(runtime.finish_frame())
            if diagnostics is None:
                continue
            if clock == "realtime":
                deferred.append((runtime, runtime.take_scoring(), row))
            else:
                diagnostics.write({**row, **runtime.score_last()})
        bus.put(keys.frame_done(agent), FrameDone(agent=agent, frame=tick.frame, vehicle_ids=list(runtimes)).encode())
        frames += 1
    if deferred:
        log.info("%s scores the reconstructions of %d reports", agent, len(deferred))
    for runtime, scoring, row in deferred:
        diagnostics.write({**row, **runtime.score_pending(scoring)})
    log.info("%s stops after %d frames; %d messages refused", agent, frames, refusals.total)
    return frames


def newest_tick(items, refusals: Refusals) -> tuple[Tick | None, int]:
    """The tick to act on among the samples waiting (oldest first) and how many good ones it
    skips: a stop tick wins; every sample is decoded, so a malformed one is refused even when a
    newer tick makes it moot."""
    good = [t for t in (refusals.decode(Tick, item.key, item.payload) for item in items) if t is not None]
    stops = [t for t in good if t.stop]
    if stops:
        return stops[0], 0
    return (good[-1], len(good) - 1) if good else (None, 0)


def _resend_poses(runtimes: dict) -> None:
    """A receiver came up without the poses its dead reckoning starts from: every hosted
    vehicle's next report carries its own."""
    for runtime in runtimes.values():
        runtime.resend_ego()


class PresenceWatch:
    """Whether an agent (the cell's edge, the emulator) holds its liveliness token; `poll` says
    when one reappeared."""

    def __init__(self, inbox):
        self.inbox = inbox
        self.live = False
        self.appearances = 0

    def poll(self) -> bool:
        came = False
        for item in self.inbox.drain():
            if item.deleted:
                self.live = False
            else:
                came = came or not self.live
                self.live = True
        self.appearances += came
        return came and self.appearances > 1


def _wait_for_update(updates, local_map, refusals, newest: int, frame: int, wait_s: float) -> int:
    deadline = time.monotonic() + wait_s
    while newest < frame and time.monotonic() < deadline:
        item = updates.get(timeout_s=max(0.0, deadline - time.monotonic()))
        if item is None:
            break
        update = refusals.decode(MapUpdate, item.key, item.payload)
        if update is not None:
            local_map.apply(update)
            newest = max(newest, update.frame)
    if newest < frame:
        log.warning("no map update of frame %d within %.1f s; deciding on the map of frame %d", frame, wait_s, newest)
    return newest


def main(config, transport, *, vehicle_ids: list[int], agent: str, clock: str, run_dir=None, score: bool = True) -> None:
    """Build the hosted vehicles from the resolved config, open the transport and serve."""
    import torch

    from adamap.representation.runtime import Representation
    from adamap.transport import Bus
    from adamap.vehicle import VehicleRuntime
    from adamap.world.sources import open_source

    torch.set_num_threads(1)
    source = open_source(config.fleet.source, seed=config.town.seed, cavs=config.fleet.cavs,
                         frames=config.fleet.frames, town=config.town, lidar=config.lidar)
    unknown = sorted(set(vehicle_ids) - set(source.cav_ids))
    if unknown:
        raise SystemExit(f"vehicles {unknown} are not CAVs of source {config.fleet.source!r} (CAVs: {source.cav_ids[:5]}...)")
    if replays(config.fleet.replay, clock=clock):
        started = time.monotonic()
        source = ReplaySource(source, vehicle_ids, frames=config.fleet.frames)
        log.info("%s: %d frames of %d vehicles ready for replay in %.1f s", agent, config.fleet.frames,
                 len(vehicle_ids), time.monotonic() - started)
    representation = Representation.load(config.representation.weights or None, encode_dtype=config.representation.encode_dtype)
    runtimes = {vid: VehicleRuntime(vid, source=source, config=config, representation=representation, score=score)
                for vid in vehicle_ids}
    refusals = Refusals(agent, run_dir)
    diagnostics = JsonLines(f"{run_dir}/vehicle-diagnostics-{agent}.jsonl") if run_dir else None
    with Bus(transport) as bus:
        run(bus, runtimes, agent=agent, clock=clock, local_map=LocalMap(), refusals=refusals, diagnostics=diagnostics,
            downlink=config.channel.downlink)
    if diagnostics is not None:
        diagnostics.close()
    refusals.close()


REPLAY_MODES = ("auto", "on", "off")


def replays(mode: str, *, clock: str) -> bool:
    """Whether a vehicle agent replays pre-computed frames (`FleetConfig.replay`)."""
    if mode not in REPLAY_MODES:
        raise ValueError(f"fleet.replay must be one of {', '.join(REPLAY_MODES)}, got {mode!r}")
    return mode == "on" or (mode == "auto" and clock == "realtime")


class ReplaySource:
    """A sensor source whose frames of `vehicle_ids` were all computed up front (a recorded drive).

    `frame(vehicle_id, index)` serves them from memory; everything else is the wrapped source's.
    The frames are the wrapped source's own, so a replayed run sees exactly what a live one does.
    """

    def __init__(self, source, vehicle_ids: list[int], *, frames: int):
        self.source = source
        count = min(frames, source.num_frames)
        self._frames = {(vid, k): source.frame(vid, k) for k in range(count) for vid in vehicle_ids}

    def frame(self, vehicle_id: int, index: int):
        cached = self._frames.get((vehicle_id, index))
        return cached if cached is not None else self.source.frame(vehicle_id, index)

    def __getattr__(self, name):
        return getattr(self.source, name)
