"""The edge-agent process: one cell's global map.

Ports:
    subscribes  adamap/cell/{cell}/uplink/*        DeliveredReport (from the channel emulator)
                adamap/clock                       Tick
                adamap/presence/vehicle/* (liveliness)   which vehicles are up
    puts        adamap/map/updates                 MapUpdate (delta each frame, snapshot every K)
                adamap/records/edge                per-frame summary (JSON), for displays
    serves      adamap/cell/{cell}/map/snapshot    MapUpdate snapshot, on request
    token       adamap/presence/edge/{cell}

A frame is processed once every live vehicle's report of it has been delivered (or reported
lost), or its deadline passes (long in lock-step, a few hundred ms in real time); in lock-step
its map update then lets the clock tick on.

Faults: a delivered report is admitted only when its envelope and inner report both decode, agree
with each other and with the key they came on, and are not a second copy of a report in hand
(anything else is refused and counted; in lock-step the inner report is decoded, and refused if
bad, when its frame is processed, or at once when a second copy comes while it waits); a
malformed presence key is refused; reports of frames whose tick never came are dropped after a
few frames. Started with `resume`, the edge restores
its map from the run folder's map-update log (the last published state), keeps its object ids
and sends a snapshot with its first update, so that every local map is put right at once.
"""

from __future__ import annotations

import gc
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from adamap import keys
from adamap.edge import Arrival, EdgeFrame, EdgeRuntime, published_state, restore_map
from adamap.records import JsonLines
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport, MapUpdate, Tick

log = logging.getLogger(__name__)

EDGE_FRAMES = "edge-frames.jsonl"
"""Per processed frame: reports, wall time from tick to update, edge time, the map's object ids."""

PORTS = {
    "subscribes": {keys.cell_delivered_uplink("{cell}"): "DeliveredReport", keys.clock(): "Tick",
                   keys.all_vehicle_presence(): "liveliness"},
    "puts": {keys.map_updates(): "MapUpdate", keys.records("edge"): "json"},
    "serves": {keys.map_snapshot("{cell}"): "MapUpdate"},
}


@dataclass
class FrameBook:
    """Which reports of which frames have arrived, and which vehicles are live."""

    live: set[int] = field(default_factory=set)
    bad_tokens: set[str] = field(default_factory=set)
    """Malformed presence keys alive now (refused once: Zenoh may report a token twice, from the
    liveliness history and live, as the subscription starts)."""
    pending: dict[int, dict[int, Arrival | DeliveredReport]] = field(default_factory=dict)
    """Per frame and vehicle: its arrival (real time, decoded at once) or its delivered report
    (lock-step: the inner report is decoded when the frame is processed)."""
    ticks: dict[int, tuple[int, float]] = field(default_factory=dict)
    done: set[int] = field(default_factory=set)
    ingested: set[tuple[int, int]] = field(default_factory=set)
    stamps: dict[int, int] = field(default_factory=dict)
    late: int = 0
    untimed: int = 0
    newest_tick: int = -1

    def add(self, arrival: Arrival | DeliveredReport) -> None:
        message = arrival.delivered if isinstance(arrival, Arrival) else arrival
        if message.frame in self.done:
            self.late += 1
            log.warning("late report of vehicle %d for finished frame %d dropped", message.vehicle_id, message.frame)
            return
        self.pending.setdefault(message.frame, {})[message.vehicle_id] = arrival

    def held(self, message: DeliveredReport) -> Arrival | DeliveredReport | None:
        """The report of `message`'s vehicle and frame in hand, if any."""
        return self.pending.get(message.frame, {}).get(message.vehicle_id)

    def replace(self, held: Arrival | DeliveredReport, by: Arrival | None) -> None:
        """Put `by` in the place of `held` (None: drop it)."""
        message = held.delivered if isinstance(held, Arrival) else held
        if by is None:
            del self.pending[message.frame][message.vehicle_id]
        else:
            self.pending[message.frame][message.vehicle_id] = by

    def prune(self, *, keep_frames: int = 3) -> None:
        """Drop reports of frames that never got a tick and lie `keep_frames` behind the newest one
        (an edge that restarted missed their ticks), so the book stays bounded."""
        for frame in [f for f in self.pending if f not in self.ticks and f < self.newest_tick - keep_frames]:
            dropped = self.pending.pop(frame)
            self.untimed += len(dropped)
            self.done.add(frame)
            log.warning("frame %d: its tick never came; %d reports dropped", frame, len(dropped))

    def complete(self, frame: int) -> bool:
        got = self.pending.get(frame, {})
        return self.live.issubset(got)

    def take(self, frame: int) -> list[Arrival | DeliveredReport]:
        self.done.add(frame)
        self.ticks.pop(frame, None)
        return list(self.pending.pop(frame, {}).values())


def run(bus, runtime: EdgeRuntime, *, records: JsonLines, quality: JsonLines | None = None,
        scorer=None, update_log=None, deadline_s: float = 30.0, poll_s: float = 0.02, clock: str = "lockstep",
        frames: JsonLines | None = None) -> None:
    """Serve until a stop tick arrives (and the frames in hand are processed)."""
    deliveries = bus.subscribe(keys.cell_delivered_uplink(runtime.cell_id))
    ticks = bus.subscribe(keys.clock())
    presence = bus.watch_presence(keys.all_vehicle_presence())
    latest_snapshot = {"bytes": runtime.snapshot(frame=max(0, runtime.map.published.frame), stamp_ns=runtime.map.published.stamp_ns).encode()}
    bus.serve(keys.map_snapshot(runtime.cell_id), lambda: latest_snapshot["bytes"])
    gc.collect()
    gc.freeze()  # the weights and the warmed-up state: full collections no longer walk them
    bus.declare_token(keys.edge_presence(runtime.cell_id))
    book = FrameBook()
    stopping = False
    while True:
        _presence(presence, book, runtime.refusals)
        for item in ticks.drain():
            tick = runtime.refusals.decode(Tick, item.key, item.payload)
            if tick is None:
                continue
            if tick.stop:
                stopping = True
            elif tick.frame not in book.done:
                book.ticks[tick.frame] = (tick.stamp_ns, time.monotonic())
                book.stamps[tick.frame] = tick.stamp_ns
                book.newest_tick = max(book.newest_tick, tick.frame)
        sample = deliveries.get(timeout_s=poll_s)
        fresh = []
        for item in ([sample] if sample else []) + deliveries.drain():
            arrival = admit(item, book, runtime, decode=clock == "realtime")
            if arrival is None:
                continue
            if clock == "realtime":
                fresh.append((arrival, time.time_ns()))
                if arrival.delivered.frame in book.done:
                    continue  # a late report: it still goes into the map and the records, below
            book.add(arrival)
        if clock == "realtime":
            _ingest_live(runtime, book, fresh, records)
        for frame in sorted(book.ticks):
            waited = time.monotonic() - book.ticks[frame][1]
            if frame in book.ticks and (book.complete(frame) or waited > deadline_s):
                if waited > deadline_s:
                    log.warning("frame %d: deadline passed, missing vehicles %s", frame,
                                sorted(book.live - set(book.pending.get(frame, {}))))
                _finish(bus, runtime, book, frame, records, quality, scorer, latest_snapshot, update_log, clock, frames)
        book.prune()
        if stopping and not book.ticks:
            break
    log.info("edge stops after %d frames; %d messages refused, %d late and %d untimed reports dropped",
             runtime.frames_done, runtime.refusals.total, book.late, book.untimed)


def admit(item, book: FrameBook, runtime: EdgeRuntime, *, decode: bool = True) -> Arrival | DeliveredReport | None:
    """The arrival (delivered report and its decoded inner report) of a sample, or None after refusing it.

    Refused: anything that does not decode, an envelope whose vehicle or cell is not the key's,
    an inner report that does not decode or names another vehicle or frame, and a second copy of
    a report already in hand (so a bad or repeated message never displaces a good one).
    With `decode` False (lock-step) the checked envelope comes back and the inner report is decoded,
    and refused if bad, when its frame is processed: the edge's work on it, timed there as before,
    then runs while the vehicles wait for the next tick instead of competing with them for the cores.
    """
    refusals = runtime.refusals
    message = refusals.decode(DeliveredReport, item.key, item.payload)
    if message is None:
        return None
    try:
        key_vehicle = keys.vehicle_id_of(item.key)
    except ValueError:
        key_vehicle = None
    if key_vehicle != message.vehicle_id or message.cell_id != runtime.cell_id:
        refusals.refuse(item.key, f"envelope of vehicle {message.vehicle_id}, cell {message.cell_id} on another key", size_bytes=len(item.payload))
        return None
    held = book.held(message)
    if isinstance(held, DeliveredReport):  # its inner report not decoded yet: a bad one must not keep this one out
        decoded = runtime.arrival(held)
        book.replace(held, decoded)
        held = decoded
    if held is not None:
        refusals.refuse(item.key, f"second report of vehicle {message.vehicle_id} for frame {message.frame}", size_bytes=len(item.payload))
        return None
    return runtime.arrival(message) if decode else message


def _presence(inbox, book: FrameBook, refusals: Refusals) -> None:
    for item in inbox.drain():
        try:
            vehicle_id = keys.vehicle_id_of(item.key)
        except ValueError:
            if item.deleted:
                book.bad_tokens.discard(item.key)
            elif item.key not in book.bad_tokens:
                book.bad_tokens.add(item.key)
                refusals.refuse(item.key, "liveliness token with no vehicle id in its key")
            continue
        if item.deleted:
            book.live.discard(vehicle_id)
            log.info("vehicle %d left", vehicle_id)
        else:
            if vehicle_id not in book.live:
                log.info("vehicle %d present", vehicle_id)
            book.live.add(vehicle_id)


def _ingest_live(runtime: EdgeRuntime, book: FrameBook, fresh: list, records: JsonLines) -> None:
    """Real time: put what just arrived into the map at once, frame by frame."""
    by_frame: dict[int, list] = {}
    for arrival, received_ns in fresh:
        by_frame.setdefault(arrival.delivered.frame, []).append((arrival, received_ns))
    for frame, items in by_frame.items():
        stamp_ns = book.stamps.get(frame)
        if stamp_ns is None:
            continue  # its tick is not in yet; it is processed when the frame closes
        for record in runtime.ingest_live([a for a, _ in items], stamp_ns=stamp_ns,
                                          received_wall_ns={a.delivered.vehicle_id: t for a, t in items}):
            records.write(record)
        book.ingested.update((frame, a.delivered.vehicle_id) for a, _ in items)


def _finish(bus, runtime: EdgeRuntime, book: FrameBook, frame: int, records: JsonLines, quality, scorer, latest,
            update_log=None, clock: str = "lockstep", frames: JsonLines | None = None) -> EdgeFrame:
    stamp_ns, ticked = book.ticks[frame]
    delivered = book.take(frame)
    if clock == "realtime":
        late = [a for a in delivered if (frame, a.delivered.vehicle_id) not in book.ingested]
        now = time.time_ns()
        result_records = runtime.ingest_live(late, stamp_ns=stamp_ns, received_wall_ns={a.delivered.vehicle_id: now for a in late}) if late else []
        book.ingested = {key for key in book.ingested if key[0] != frame}
        result = EdgeFrame(runtime.finish_frame(frame=frame, stamp_ns=stamp_ns), result_records, 0.0, 0.0, 0.0, 0)
    else:
        result = runtime.process_frame(frame=frame, stamp_ns=stamp_ns, delivered=delivered)
    if runtime.resumed and not any(u.kind == "snapshot" for u in result.updates):
        result.updates.append(runtime.snapshot(frame=frame, stamp_ns=stamp_ns))  # put every local map right
    runtime.resumed = False
    for update in result.updates:
        payload = update.encode()
        if update.kind == "snapshot":
            latest["bytes"] = payload
        bus.put(keys.map_updates(), payload)
        if update_log is not None:
            update_log.append(payload)
    for record in result.records:
        records.write(record)
    if scorer is not None:
        result.quality = scorer(frame, runtime)
        if quality is not None and result.quality is not None:
            quality.write({"frame": frame, **result.quality})
    totals = sorted(r.total_ms for r in result.records if not r.lost)
    bus.put(keys.records("edge"), json.dumps({
        "frame": frame, "reports": len(result.records), "lost": sum(r.lost for r in result.records),
        "total_ms": totals, "bytes": sum(r.size_bytes for r in result.records),
        "edge_ms": result.edge_ms, "decode_ms": result.decode_ms, "match_ms": result.match_ms,
    }).encode(), block=False)
    if frames is not None:
        frames.write({"frame": frame, "reports": len(result.records), "lost": sum(r.lost for r in result.records),
                      "wall_ms": (time.monotonic() - ticked) * 1e3, "edge_ms": result.edge_ms,
                      "decode_ms": result.decode_ms, "match_ms": result.match_ms, "batches": result.batches,
                      **{name: value for name, value in result.extra.items() if isinstance(value, (int, float))},
                      "objects": len(runtime.map), "object_ids": [int(i) for i in runtime.map.object_ids()],
                      "refused": runtime.refusals.total, "wall_time_s": time.time()})
    return result


def resume(runtime: EdgeRuntime, log_path) -> int:
    """Restore the map from a map-update log (an edge started again in its run folder); objects restored."""
    from adamap.viewer import read_map_updates

    path = Path(log_path)
    if not path.exists():
        log.warning("resume: no map-update log at %s; starting with an empty map", path)
        return 0
    updates = [u for u in (runtime.refusals.decode(MapUpdate, str(path), p) for p in read_map_updates(path)) if u is not None]
    restored = restore_map(runtime.map, published_state(updates))
    runtime.resumed = True
    log.info("resumed from %d map updates up to frame %d: %d objects", len(updates), runtime.map.published.frame, restored)
    return restored


def main(config, transport, *, run_dir, cell_id: int = 0, score_source: str | None = None, deadline_s: float | None = None,
         clock: str = "lockstep", resume_map: bool = False) -> None:
    """Build the edge runtime from the resolved config, open the transport and serve."""
    import torch

    from adamap.edge_scoring import make_scorer
    from adamap.records import QUALITY, RECORDS
    from adamap.refusals import Refusals
    from adamap.representation.runtime import Representation
    from adamap.shapes import ShapeDecoder
    from adamap.transport import Bus
    from adamap.viewer import MAP_UPDATES, MapUpdateLog

    torch.set_num_threads(1)
    refusals = Refusals("edge", run_dir)
    decoder = ShapeDecoder(Representation.load(config.representation.weights or None, decode_dtype=config.representation.decode_dtype),
                           refuse=refusals.refuse)
    runtime = EdgeRuntime(config, decoder=decoder, cell_id=cell_id, refusals=refusals)
    runtime.warm_up()  # before the edge's token: the clock starts once every process is up
    scorer = make_scorer(score_source, config) if score_source else None
    if resume_map:
        resume(runtime, Path(run_dir) / MAP_UPDATES)
    with (JsonLines(f"{run_dir}/{RECORDS}") as records, JsonLines(f"{run_dir}/{QUALITY}") as quality,
          MapUpdateLog(f"{run_dir}/{MAP_UPDATES}") as update_log, JsonLines(f"{run_dir}/{EDGE_FRAMES}") as frames,
          Bus(transport) as bus):
        run(bus, runtime, records=records, quality=quality, scorer=scorer, update_log=update_log, clock=clock,
            deadline_s=deadline_s if deadline_s is not None else _deadline_s(config, clock), frames=frames)
    refusals.close()


def _deadline_s(config, clock: str) -> float:
    """How long a frame waits for its reports: long in lock-step, a few frames in real time."""
    if clock == "realtime":
        return config.fleet.realtime_deadline_ms / 1e3
    return config.fleet.tick_deadline_ms / 1e3
