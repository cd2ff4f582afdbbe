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
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

from adamap import keys
from adamap.edge import EdgeFrame, EdgeRuntime
from adamap.records import JsonLines
from adamap.schema import DeliveredReport, Tick

log = logging.getLogger(__name__)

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
    pending: dict[int, dict[int, DeliveredReport]] = field(default_factory=dict)
    ticks: dict[int, tuple[int, float]] = field(default_factory=dict)
    done: set[int] = field(default_factory=set)

    def add(self, message: DeliveredReport) -> None:
        if message.frame in self.done:
            log.warning("late report of vehicle %d for finished frame %d dropped", message.vehicle_id, message.frame)
            return
        self.pending.setdefault(message.frame, {})[message.vehicle_id] = message

    def complete(self, frame: int) -> bool:
        got = self.pending.get(frame, {})
        return self.live.issubset(got)

    def take(self, frame: int) -> list[DeliveredReport]:
        self.done.add(frame)
        self.ticks.pop(frame, None)
        return list(self.pending.pop(frame, {}).values())


def run(bus, runtime: EdgeRuntime, *, records: JsonLines, quality: JsonLines | None = None,
        scorer=None, deadline_s: float = 30.0, poll_s: float = 0.02) -> None:
    """Serve until a stop tick arrives (and the frames in hand are processed)."""
    deliveries = bus.subscribe(keys.cell_delivered_uplink(runtime.cell_id))
    ticks = bus.subscribe(keys.clock())
    presence = bus.watch_presence(keys.all_vehicle_presence())
    latest_snapshot = {"bytes": runtime.snapshot(frame=0, stamp_ns=0).encode()}
    bus.serve(keys.map_snapshot(runtime.cell_id), lambda: latest_snapshot["bytes"])
    bus.declare_token(keys.edge_presence(runtime.cell_id))
    book = FrameBook()
    stopping = False
    while True:
        _presence(presence, book)
        for item in ticks.drain():
            tick = runtime.refusals.decode(Tick, item.key, item.payload)
            if tick is None:
                continue
            if tick.stop:
                stopping = True
            else:
                book.ticks[tick.frame] = (tick.stamp_ns, time.monotonic())
        sample = deliveries.get(timeout_s=poll_s)
        for item in ([sample] if sample else []) + deliveries.drain():
            message = runtime.refusals.decode(DeliveredReport, item.key, item.payload)
            if message is not None:
                book.add(message)
        for frame in sorted(book.ticks):
            waited = time.monotonic() - book.ticks[frame][1]
            if book.complete(frame) or waited > deadline_s:
                if waited > deadline_s:
                    log.warning("frame %d: deadline passed, missing vehicles %s", frame,
                                sorted(book.live - set(book.pending.get(frame, {}))))
                _finish(bus, runtime, book, frame, records, quality, scorer, latest_snapshot)
        if stopping and not book.ticks:
            break
    log.info("edge stops after %d frames; %d messages refused", runtime.frames_done, runtime.refusals.total)


def _presence(inbox, book: FrameBook) -> None:
    for item in inbox.drain():
        vehicle_id = keys.vehicle_id_of(item.key)
        if item.deleted:
            book.live.discard(vehicle_id)
            log.info("vehicle %d left", vehicle_id)
        else:
            book.live.add(vehicle_id)


def _finish(bus, runtime: EdgeRuntime, book: FrameBook, frame: int, records: JsonLines, quality, scorer, latest) -> EdgeFrame:
    stamp_ns, _ = book.ticks[frame]
    result = runtime.process_frame(frame=frame, stamp_ns=stamp_ns, delivered=book.take(frame))
    for update in result.updates:
        payload = update.encode()
        if update.kind == "snapshot":
            latest["bytes"] = payload
        bus.put(keys.map_updates(), payload)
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
    return result


def main(config, transport, *, run_dir, cell_id: int = 0, score_source: str | None = None, deadline_s: float | None = None) -> None:
    """Build the edge runtime from the resolved config, open the transport and serve."""
    import torch

    from adamap.edge_scoring import make_scorer
    from adamap.records import QUALITY, RECORDS
    from adamap.refusals import Refusals
    from adamap.representation.runtime import Representation
    from adamap.shapes import ShapeDecoder
    from adamap.transport import Bus

    torch.set_num_threads(1)
    refusals = Refusals("edge", run_dir)
    decoder = ShapeDecoder(Representation.load(config.representation.weights or None), refuse=refusals.refuse)
    runtime = EdgeRuntime(config, decoder=decoder, cell_id=cell_id, refusals=refusals)
    scorer = make_scorer(score_source, config) if score_source else None
    with JsonLines(f"{run_dir}/{RECORDS}") as records, JsonLines(f"{run_dir}/{QUALITY}") as quality, Bus(transport) as bus:
        run(bus, runtime, records=records, quality=quality, scorer=scorer,
            deadline_s=deadline_s if deadline_s is not None else config.fleet.tick_deadline_ms / 1e3)
    refusals.close()
