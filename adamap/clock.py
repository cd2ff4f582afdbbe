"""The clocks that drive a fleet: lock-step frame ticks and a real-time 10 Hz clock.

Lock-step: tick frame k, wait until the edge's map update of frame k is out (or a deadline
passes), then tick k + 1. While no edge holds its liveliness token, a frame is over once every
live vehicle's agent said it published it (`FrameDone`), so the fleet goes on without waiting a
whole deadline per frame for an edge that is restarting. Real time: tick every 1 / rate seconds of wall time, whatever happens.
Both publish `Tick` on `adamap/clock`; agents run the same code under either.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

from adamap import keys
from adamap.refusals import Refusals
from adamap.schema import FrameDone, MapUpdate, Tick

log = logging.getLogger(__name__)


def frame_stamp_ns(frame: int, *, rate_hz: float, start_ns: int = 0) -> int:
    """The sensing time of frame `frame` on the scenario's time line."""
    return start_ns + int(round(frame * 1e9 / rate_hz))


@dataclass
class FrameStats:
    """What the edge said of the frames so far (from its records key)."""

    totals_ms: list[float] = field(default_factory=list)
    bytes_per_frame: list[int] = field(default_factory=list)
    reports: int = 0
    lost: int = 0

    def add(self, row: dict) -> None:
        self.totals_ms.extend(row.get("total_ms", []))
        self.bytes_per_frame.append(int(row.get("bytes", 0)))
        self.reports += int(row.get("reports", 0))
        self.lost += int(row.get("lost", 0))

    def p99_ms(self) -> float | None:
        if not self.totals_ms:
            return None
        ordered = sorted(self.totals_ms)
        return ordered[min(len(ordered) - 1, int(round(0.99 * (len(ordered) - 1))))]


class FleetClock:
    """Publishes ticks and follows the edge's map updates and frame records."""

    def __init__(self, bus, *, run_id: str, rate_hz: float, mode: str):
        self.bus, self.run_id, self.rate_hz, self.mode = bus, run_id, rate_hz, mode
        self.updates = bus.subscribe(keys.map_updates())
        self.edge_rows = bus.subscribe(keys.records("edge"))
        self.refusals = Refusals("clock")
        self.stats = FrameStats()
        self.start_ns = time.time_ns() if mode == "realtime" else 0
        self.newest_update = -1
        self._edge = bus.watch_presence(keys.edge_presence(0))
        self._vehicles = bus.watch_presence(keys.all_vehicle_presence())
        self._done = bus.subscribe(keys.all_frame_done())
        self.edge_live = False
        self.live_vehicles: set[int] = set()
        self.done_vehicles: dict[int, set[int]] = {}

    def start(self) -> None:
        """Real time: frame 0 is due now (call it when the fleet is ready, so no frame starts late)."""
        if self.mode == "realtime":
            self.start_ns = time.time_ns()

    def tick(self, frame: int) -> None:
        stamp = frame_stamp_ns(frame, rate_hz=self.rate_hz, start_ns=self.start_ns)
        self.bus.put(keys.clock(), Tick(frame=frame, stamp_ns=stamp, run_id=self.run_id).encode())

    def stop(self) -> None:
        self.bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id=self.run_id, stop=True).encode())

    def poll(self) -> None:
        for item in self._edge.drain():
            self.edge_live = not item.deleted
        for item in self._vehicles.drain():
            try:
                vehicle_id = keys.vehicle_id_of(item.key)
            except ValueError:
                self.refusals.refuse(item.key, "liveliness token with no vehicle id in its key")
                continue
            (self.live_vehicles.discard if item.deleted else self.live_vehicles.add)(vehicle_id)
        for item in self._done.drain():
            done = self.refusals.decode(FrameDone, item.key, item.payload)
            if done is not None:
                self.done_vehicles.setdefault(done.frame, set()).update(done.vehicle_ids)
        for item in self.updates.drain():
            update = self.refusals.decode(MapUpdate, item.key, item.payload)
            if update is not None:
                self.newest_update = max(self.newest_update, update.frame)
        for item in self.edge_rows.drain():
            try:
                self.stats.add(json.loads(item.payload))
            except (ValueError, TypeError):
                self.refusals.refuse(item.key, "edge record is not JSON")

    def published_without_edge(self, frame: int) -> bool:
        """No edge is up, and every live vehicle (at least one) had its agent publish `frame`."""
        return not self.edge_live and bool(self.live_vehicles) and self.live_vehicles <= self.done_vehicles.get(frame, set())

    def wait_update(self, frame: int, *, deadline_s: float) -> bool:
        """Lock-step: wait until the map update of `frame` is out; False when the deadline passed,
        or early when no edge is up and every live vehicle published the frame."""
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            self.poll()
            if self.newest_update >= frame:
                return True
            if self.published_without_edge(frame):
                log.warning("frame %d: no edge is up; going on without its map update", frame)
                return False
            item = self.updates.get(timeout_s=min(0.05, max(0.0, end - time.monotonic())))
            if item is not None:
                update = self.refusals.decode(MapUpdate, item.key, item.payload)
                if update is not None:
                    self.newest_update = max(self.newest_update, update.frame)
        self.poll()
        return self.newest_update >= frame

    def wait_until(self, frame: int) -> None:
        """Real time: sleep until frame `frame`'s wall time."""
        due = (self.start_ns + frame * 1e9 / self.rate_hz) / 1e9
        while True:
            self.poll()
            remaining = due - time.time()
            if remaining <= 0:
                return
            time.sleep(min(remaining, 0.01))
