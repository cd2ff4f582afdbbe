"""A finished run as a recording: its latency records and, when the run kept them, its map updates."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from adamap.records import RECORDS, read_records
from adamap.refusals import Refusals
from adamap.schema import MapUpdate
from adamap.viewer.logger import MapLogger
from adamap.viewer.updatelog import MAP_UPDATES, read_map_updates

log = logging.getLogger(__name__)


@dataclass
class ReplayStats:
    """What a replay logged."""

    records: int = 0
    updates: int = 0
    refused: int = 0
    frames: int = 0


def replay_run(run_dir: str | Path, logger: MapLogger) -> ReplayStats:
    """Log a run folder's `records.jsonl` latency series and its `map-updates.msgpack` (if any).

    Raises FileNotFoundError when the folder has neither.
    """
    run_dir = Path(run_dir)
    updates_path, records_path = run_dir / MAP_UPDATES, run_dir / RECORDS
    if not updates_path.exists() and not records_path.exists():
        raise FileNotFoundError(f"{run_dir} holds neither {RECORDS} nor {MAP_UPDATES}: is it a run folder?")
    stats, refusals = ReplayStats(), Refusals("viewer")
    frames: set[int] = set()
    if updates_path.exists():
        for payload in read_map_updates(updates_path):
            update = refusals.decode(MapUpdate, str(updates_path), payload)
            if update is not None:
                logger.log_update(update)
                stats.updates += 1
                frames.add(update.frame)
    for record in read_records(run_dir):
        logger.log_latency_record(record)
        stats.records += 1
        frames.add(record.frame)
    stats.refused, stats.frames = refusals.total, len(frames)
    return stats
