"""The live viewer loop: subscribe, catch up from a snapshot, then log what arrives.

It never slows the fleet: it only subscribes (no put, no blocking publisher of its own), and its
inboxes are latest-only rings, so a viewer that cannot keep up drops the oldest messages instead of
building a backlog. Updates waiting together are applied in order and logged once. When map
updates were dropped (deltas lost), it asks the edge for a fresh snapshot to resynchronise.
"""

from __future__ import annotations

import json
import logging
import threading
from dataclasses import dataclass

from adamap import keys
from adamap.refusals import Refusals
from adamap.schema import MapUpdate, Tick, VehicleReport
from adamap.viewer.logger import MapLogger

log = logging.getLogger(__name__)


@dataclass
class ViewerStats:
    """What a viewer session did: updates applied, snapshots taken, messages dropped or refused."""

    updates: int = 0
    snapshots: int = 0
    resyncs: int = 0
    skipped_stale: int = 0
    reports: int = 0
    edge_records: int = 0
    dropped: int = 0
    refused: int = 0
    stopped_by_tick: bool = False


class ViewerLoop:
    """The viewer's subscriptions and one step of its loop; `run_viewer` drives it."""

    def __init__(self, bus, logger: MapLogger, *, latest_only: int = 8, reports: bool = False,
                 cell_id: int = 0, snapshot_timeout_s: float = 2.0):
        self.bus, self.logger, self.cell_id = bus, logger, cell_id
        self.snapshot_timeout_s = snapshot_timeout_s
        self.refusals = Refusals("viewer")
        self.stats = ViewerStats()
        self.applied_frame = -1
        self.updates = bus.subscribe(keys.map_updates(), latest_only=latest_only)
        self.clock = bus.subscribe(keys.clock(), latest_only=latest_only)
        self.edge_rows = bus.subscribe(keys.records("edge"), latest_only=latest_only)
        self.reports = bus.subscribe(keys.all_vehicle_descriptors(), latest_only=max(64, 16 * latest_only)) if reports else None
        self._seen_dropped = 0

    def catch_up(self) -> bool:
        """Ask the edge for a snapshot and log it; False when no edge answered."""
        for payload in self.bus.query(keys.map_snapshot(self.cell_id), timeout_s=self.snapshot_timeout_s):
            update = self.refusals.decode(MapUpdate, keys.map_snapshot(self.cell_id), payload)
            if update is not None and update.frame >= self.applied_frame:
                self.logger.log_update(update)
                self.applied_frame = update.frame
                self.stats.snapshots += 1
                return True
        return False

    def step(self, *, timeout_s: float = 0.1) -> bool:
        """Wait up to `timeout_s` for updates, log everything waiting; False once a stop tick came."""
        first = self.updates.get(timeout_s=timeout_s)
        waiting = ([first] if first is not None else []) + self.updates.drain()
        if self.updates.dropped > self._seen_dropped:
            self.stats.dropped += self.updates.dropped - self._seen_dropped
            self._seen_dropped = self.updates.dropped
            self.stats.resyncs += 1
            self.catch_up()
        self._log_updates(waiting)
        self._log_reports()
        self._log_edge_rows()
        return not self._stop_requested()

    def _log_updates(self, items) -> None:
        fresh = []
        for item in items:
            update = self.refusals.decode(MapUpdate, item.key, item.payload)
            if update is None:
                continue
            if update.frame < self.applied_frame or (update.frame == self.applied_frame and update.kind == "delta"):
                self.stats.skipped_stale += 1
                continue
            fresh.append(update)
            self.applied_frame = max(self.applied_frame, update.frame)
        fresh.sort(key=lambda update: update.frame)
        self.logger.log_updates(fresh)
        self.stats.updates += len(fresh)

    def _log_reports(self) -> None:
        if self.reports is None:
            return
        for item in self.reports.drain():
            report = self.refusals.decode(VehicleReport, item.key, item.payload)
            if report is not None:
                self.logger.log_report(report)
                self.stats.reports += 1

    def _log_edge_rows(self) -> None:
        for item in self.edge_rows.drain():
            try:
                row = json.loads(item.payload)
                self.logger.log_edge_record(row)
                self.stats.edge_records += 1
            except (ValueError, TypeError, KeyError):
                self.refusals.refuse(item.key, "edge record is not a JSON frame record")

    def _stop_requested(self) -> bool:
        for item in self.clock.drain():
            tick = self.refusals.decode(Tick, item.key, item.payload)
            if tick is not None and tick.stop:
                self.stats.stopped_by_tick = True
                return True
        return False


def run_viewer(bus, logger: MapLogger, *, latest_only: int = 8, reports: bool = False, cell_id: int = 0,
               stop: threading.Event | None = None, snapshot_timeout_s: float = 2.0,
               poll_s: float = 0.1) -> ViewerStats:
    """Follow the map on `bus` into `logger` until a stop tick, `stop` is set, or Ctrl-C.

    Subscribes first, then queries a snapshot (a late joiner catches up), then logs updates,
    reports (when `reports`) and edge records as they come, keeping only the newest
    `latest_only` of each when it falls behind. The caller owns and closes `bus`.
    """
    loop = ViewerLoop(bus, logger, latest_only=latest_only, reports=reports, cell_id=cell_id,
                      snapshot_timeout_s=snapshot_timeout_s)
    if not loop.catch_up():
        log.info("viewer: no snapshot answered on %s; following updates", keys.map_snapshot(cell_id))
    try:
        while stop is None or not stop.is_set():
            if not loop.step(timeout_s=poll_s):
                break
    except KeyboardInterrupt:
        log.info("viewer: interrupted")
    loop.stats.refused = loop.refusals.total
    return loop.stats
