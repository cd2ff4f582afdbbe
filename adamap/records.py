"""Run folders and the per-CAV-per-frame latency records every run writes.

A run folder holds `config.toml` (the resolved config), `records.jsonl` (one `LatencyRecord`
per CAV per frame, written by the edge), `quality.jsonl` (the map's quality per frame, where the
source has ground truth), `refused.jsonl` (every refused message, by any process), each
process's log, and `summary.json` (computed from the records at the end of the run).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

RECORDS = "records.jsonl"
QUALITY = "quality.jsonl"
REFUSED = "refused.jsonl"
SUMMARY = "summary.json"
CONFIG = "config.toml"


@dataclass
class LatencyRecord:
    """End-to-end latency of one CAV in one frame, and its parts (milliseconds, bytes).

    In lock-step total_ms = vehicle_ms + transmission_ms + edge_queue_ms + edge_ms; in real time
    it is measured (see `latency_clock`). `lost` reports have no edge part and count as not within
    the budget.
    """

    frame: int
    vehicle_id: int
    policy: str
    vehicle_ms: float
    size_bytes: int
    transmission_ms: float
    edge_queue_ms: float
    edge_ms: float
    total_ms: float
    lost: bool
    objects_detected: int | None
    """Objects the CAV detected; None where its report does not say (reports carry only their
    compute time: `join_diagnostics` fills it in from the vehicle's diagnostics, for a report the
    channel lost too) or it was lost."""
    objects_sent: int
    objects_with_latent: int
    rf_counts: dict = field(default_factory=dict)
    area_points: int = 0
    """Scan points sent outside the objects (Where2comm's blind-spot areas)."""
    shape_bytes: int | None = None
    """Bytes of the report's point-cloud payload: its objects' shapes (latents or compressed
    points) and its area points; the rest of `size_bytes` is the header and the boxes. None in
    records written before it was counted."""
    vehicle_parts_ms: dict = field(default_factory=dict)
    transmission_parts_ms: dict = field(default_factory=dict)
    cd_m_mean: float | None = None
    compute_clock: str = "thread_cpu"
    used_tracking: bool | None = None
    """Whether the CAV's localization tracked this frame; None as `objects_detected`."""
    latency_clock: str = "emulated"
    """emulated: total = sum of the parts on the lock-step time line; wall: total measured from the
    sensing stamp on the wall clock (real time), which also holds the waits between the parts."""


def new_run_dir(out_dir: str | Path, *, label: str = "run") -> Path:
    """A fresh run folder under `out_dir`, named by time and label."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(out_dir) / f"{stamp}-{label}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = Path(f"{base}-{n}")
    path.mkdir(parents=True)
    return path


class JsonLines:
    """An append-only JSON-lines file, flushed per line so that readers see whole lines."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", buffering=1)

    def write(self, row) -> None:
        if hasattr(row, "__dataclass_fields__"):
            row = asdict(row)
        self._file.write(json.dumps(row, default=_plain) + "\n")

    def close(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} to a record")


def read_jsonl(path: str | Path) -> list[dict]:
    """Every whole line of a JSON-lines file (a torn last line is skipped)."""
    rows = []
    path = Path(path)
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def read_records(run_dir: str | Path) -> list[LatencyRecord]:
    """The latency records of a run."""
    return [LatencyRecord(**row) for row in read_jsonl(Path(run_dir) / RECORDS)]


def vehicle_diagnostics(run_dir: str | Path) -> list[dict]:
    """Every row the vehicle agents wrote about their own reports (size, stage times, reconstruction CD)."""
    rows = []
    for path in sorted(Path(run_dir).glob("vehicle-diagnostics-*.jsonl")):
        rows.extend(read_jsonl(path))
    return rows


def join_diagnostics(records: list[LatencyRecord], diagnostics: list[dict]) -> list[LatencyRecord]:
    """Give each record what its vehicle measured of that frame and kept on board: the
    reconstruction CD (`cd_m_mean`), the time of every stage (`vehicle_parts_ms`; the report
    itself carries only the total), the objects it detected and whether it tracked. Returns
    `records`."""
    by_key = {(row["vehicle_id"], row["frame"]): row for row in diagnostics}
    for record in records:
        row = by_key.get((record.vehicle_id, record.frame), {})
        record.cd_m_mean = row.get("cd_m_mean")
        for name in ("objects_detected", "used_tracking"):
            if row.get(name) is not None:
                setattr(record, name, row[name])
        if row.get("parts_ms"):
            record.vehicle_parts_ms = dict(row["parts_ms"])
    return records


def percentile(values, q: float) -> float | None:
    values = np.asarray(list(values), dtype=float)
    return float(np.percentile(values, q)) if values.size else None


def percentiles(values, qs=(50, 99)) -> dict | None:
    """{"p50": ..., "p99": ..., "max": ...} of `values` for the percentiles `qs` (linear
    interpolation, as `percentile`), or None when there are none."""
    values = np.asarray(list(values), dtype=float)
    if not values.size:
        return None
    return {**{f"p{q:g}": float(np.percentile(values, q)) for q in qs}, "max": float(values.max())}


def summarize(records: list[LatencyRecord], *, budget_ms: float = 100.0, quality: list[dict] | None = None) -> dict:
    """The figures of a run, computed from its records (and quality rows, when given)."""
    if not records:
        return {"records": 0}
    totals = [r.total_ms for r in records if not r.lost]
    within = sum(1 for r in records if not r.lost and r.total_ms <= budget_ms)
    rf_hist: dict[str, int] = {}
    for r in records:
        for rf, n in r.rf_counts.items():
            rf_hist[str(rf)] = rf_hist.get(str(rf), 0) + int(n)
    detected = sum(r.objects_detected for r in records if r.objects_detected is not None)
    tracked = [r.used_tracking for r in records if r.used_tracking is not None]
    cds = [r.cd_m_mean for r in records if r.cd_m_mean is not None]
    summary = {
        "records": len(records),
        "cavs": len({r.vehicle_id for r in records}),
        "frames": len({r.frame for r in records}),
        "lost": sum(r.lost for r in records),
        "latency_ms": {
            "mean": float(np.mean(totals)) if totals else None,
            "p50": percentile(totals, 50),
            "p90": percentile(totals, 90),
            "p99": percentile(totals, 99),
        },
        "within_h": within / len(records),
        "budget_ms": budget_ms,
        "bytes_per_cav_frame_mean": float(np.mean([r.size_bytes for r in records])),
        "shape_bytes_per_cav_frame_mean": (float(np.mean([r.shape_bytes for r in records]))
                                           if all(r.shape_bytes is not None for r in records) else None),
        "selected_share": (sum(r.objects_sent for r in records) / detected) if detected else None,
        "rf_histogram": dict(sorted(rf_hist.items(), key=lambda kv: int(kv[0]) if kv[0].isdigit() else 1e9)),
        "loss": {"cd_m_mean": float(np.mean(cds)) if cds else None, "cd_m_p95": percentile(cds, 95)},
        "parts_ms_mean": {
            "vehicle": float(np.mean([r.vehicle_ms for r in records])),
            "transmission": float(np.mean([r.transmission_ms for r in records if not r.lost] or [0.0])),
            "edge_queue": float(np.mean([r.edge_queue_ms for r in records if not r.lost] or [0.0])),
            "edge": float(np.mean([r.edge_ms for r in records if not r.lost] or [0.0])),
        },
        "tracking_share": float(np.mean(tracked)) if tracked else None,
        "compute_clock": sorted({r.compute_clock for r in records}),
    }
    if quality:
        completeness = [q["completeness"] for q in quality if q.get("completeness") is not None]
        errors = [q["position_error_mean_m"] for q in quality if q.get("position_error_mean_m") is not None]
        summary["map_completeness"] = float(np.mean(completeness)) if completeness else None
        summary["map_position_error_m_mean"] = float(np.mean(errors)) if errors else None
        for key, name in (("shape_cd_l1_m_mean", "map_shape_cd_m_mean"), ("shape_cd_l1_true_box_m_mean", "map_shape_cd_true_box_m_mean")):
            scored = [(q[key], q["shapes_scored"]) for q in quality if q.get(key) is not None and q.get("shapes_scored")]
            if scored:
                summary[name] = float(np.average([v for v, _ in scored], weights=[n for _, n in scored]))
    return summary
