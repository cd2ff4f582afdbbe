"""The figures of one run folder, read from its records (never from summary.json's numbers).

`load_run` reads the records (with the reconstruction CD each vehicle measured joined in), the
map's quality rows, the vehicles' diagnostics and the emulator's per-message log; the functions
below turn a `RunData` into results.json's METRICS and into the series the figures draw.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adamap import config as configs
from adamap.records import CONFIG, QUALITY, RECORDS, LatencyRecord, join_diagnostics, read_jsonl, summarize, vehicle_diagnostics

METRIC_KEYS = ("latency_ms", "within_h", "loss", "bytes_per_cav_frame_mean", "selected_share", "rf_histogram",
               "map_completeness")
"""The keys every METRICS of results.json has."""

LOSSLESS_CODECS = ("zstd-float32",)
"""Shape codecs that decode to the very points sent: their reconstruction CD is 0 by construction."""

_RECORD_FIELDS = {f.name for f in dataclasses.fields(LatencyRecord)}


@dataclass
class RunData:
    """One run folder, read. records: one per CAV-frame; diagnostics: the vehicles' own rows."""

    run_dir: Path
    config: configs.AdaMapConfig
    records: list[LatencyRecord]
    quality: list[dict] = field(default_factory=list)
    diagnostics: list[dict] = field(default_factory=list)
    messages: list[dict] = field(default_factory=list)

    @property
    def system(self) -> str:
        return self.config.fleet.policy


def record_of(row: dict) -> LatencyRecord:
    """A LatencyRecord from a records.jsonl row, ignoring fields this version does not know."""
    return LatencyRecord(**{k: v for k, v in row.items() if k in _RECORD_FIELDS})


def load_run(run_dir: str | Path) -> RunData:
    """Read a run folder; each record gets its vehicle's measured mean CD of that frame."""
    run_dir = Path(run_dir)
    diagnostics = vehicle_diagnostics(run_dir)
    records = join_diagnostics([record_of(row) for row in read_jsonl(run_dir / RECORDS)], diagnostics)
    return RunData(run_dir=run_dir, config=configs.load_config(run_dir / CONFIG), records=records,
                   quality=read_jsonl(run_dir / QUALITY), diagnostics=diagnostics,
                   messages=read_jsonl(run_dir / "emulator-messages.jsonl"))


def sends_lossless_shapes(run: RunData) -> bool:
    """True when the run sent shapes and every one with a lossless codec (no latent at all; boxes aside)."""
    codecs = {str(key) for r in run.records for key, n in r.rf_counts.items() if n} - {"none"}
    return bool(codecs) and codecs <= set(LOSSLESS_CODECS)


def system_metrics(run: RunData) -> dict:
    """results.json's METRICS of one run, plus a few figures the report uses."""
    summary = summarize(run.records, budget_ms=run.config.control.latency_budget_ms, quality=run.quality)
    metrics = {key: summary.get(key) for key in METRIC_KEYS}
    metrics["loss"] = metrics["loss"] or {"cd_m_mean": None, "cd_m_p95": None}
    lossless = sends_lossless_shapes(run)
    if lossless:
        metrics["loss"] = {"cd_m_mean": 0.0, "cd_m_p95": 0.0}
    totals = latencies_ms(run)
    finite = totals[np.isfinite(totals)]
    metrics.update({
        "lossless": lossless,
        "records": summary.get("records", 0),
        "cavs": summary.get("cavs", 0),
        "frames": summary.get("frames", 0),
        "lost": summary.get("lost", 0),
        "latency_ms_std": float(np.std(finite)) if finite.size else None,
        "bytes_per_frame_mean": float(np.mean(list(bytes_per_frame(run).values()))) if run.records else None,
        "area_points_per_cav_frame_mean": float(np.mean([r.area_points for r in run.records])) if run.records else None,
        "shape_bytes_per_cav_frame_mean": summary.get("shape_bytes_per_cav_frame_mean"),
        "map_shape_cd_m_mean": summary.get("map_shape_cd_m_mean"),
        "rf_mean": rf_mean(metrics["rf_histogram"] or {}),
        "parts_ms_mean": summary.get("parts_ms_mean"),
        "tracking_share": summary.get("tracking_share"),
        "budget_ms": run.config.control.latency_budget_ms,
        "bandwidth_hz": run.config.channel.bandwidth_hz,
        "run_dir": str(run.run_dir),
    })
    return metrics


def rf_mean(histogram: dict) -> float | None:
    """Mean RF over the objects sent with a latent (keys that are RFs)."""
    pairs = [(int(k), n) for k, n in histogram.items() if str(k).isdigit() and n]
    total = sum(n for _, n in pairs)
    return sum(rf * n for rf, n in pairs) / total if total else None


def latencies_ms(run: RunData) -> np.ndarray:
    """(R,) end-to-end latency of every CAV-frame; a lost report is +inf (it never arrived)."""
    return np.array([np.inf if r.lost else r.total_ms for r in run.records], dtype=float)


def losses_m(run: RunData) -> np.ndarray:
    """(R',) mean reconstruction CD of the CAV-frames that sent latents; zeros for a lossless system."""
    if sends_lossless_shapes(run):
        return np.zeros(sum(1 for r in run.records if r.objects_with_latent), dtype=float)
    return np.array([r.cd_m_mean for r in run.records if r.cd_m_mean is not None], dtype=float)


def _by_frame(run: RunData) -> dict[int, list[LatencyRecord]]:
    frames: dict[int, list[LatencyRecord]] = {}
    for record in run.records:
        frames.setdefault(record.frame, []).append(record)
    return dict(sorted(frames.items()))


def bytes_per_frame(run: RunData) -> dict[int, int]:
    """Total bytes all CAVs sent, per frame."""
    return {frame: int(sum(r.size_bytes for r in rows)) for frame, rows in _by_frame(run).items()}


def selected_share_per_frame(run: RunData) -> dict[int, float | None]:
    """Share of the detected objects that were sent, per frame."""
    out = {}
    for frame, rows in _by_frame(run).items():
        detected = sum(r.objects_detected for r in rows if r.objects_detected is not None)
        out[frame] = sum(r.objects_sent for r in rows) / detected if detected else None
    return out


def rf_counts_per_frame(run: RunData) -> dict[int, dict[str, int]]:
    """Objects sent at each RF (or codec), per frame."""
    out = {}
    for frame, rows in _by_frame(run).items():
        counts: dict[str, int] = {}
        for r in rows:
            for key, n in r.rf_counts.items():
                counts[str(key)] = counts.get(str(key), 0) + int(n)
        out[frame] = counts
    return out


def object_cds_by_rf(run: RunData) -> dict[int, list[float]]:
    """Every sent object's reconstruction CD (m), grouped by its RF (from the vehicles' diagnostics)."""
    out: dict[int, list[float]] = {}
    for row in run.diagnostics:
        for cd, rf in zip(row.get("cd_m") or [], row.get("rfs") or []):
            if cd is not None and np.isfinite(cd):
                out.setdefault(int(rf), []).append(float(cd))
    return dict(sorted(out.items()))


def module_times_ms(run: RunData) -> dict[str, np.ndarray]:
    """Per CAV-frame times of the vehicle's parts and the edge's, by part name (arrays, ms)."""
    names = sorted({k for r in run.records for k in r.vehicle_parts_ms})
    out = {name: np.array([r.vehicle_parts_ms[name] for r in run.records if name in r.vehicle_parts_ms]) for name in names}
    out["edge_ms"] = np.array([r.edge_ms for r in run.records if not r.lost])
    out["transmission_ms"] = np.array([r.transmission_ms for r in run.records if not r.lost])
    return out


def distances_m(run: RunData, positions) -> np.ndarray:
    """(R,) horizontal distance of each record's CAV to the nearest base station, metres.

    `positions(frame) -> {vehicle_id: (x, y)}` gives the CAVs' ground-truth positions.
    """
    stations = np.asarray(run.config.channel.bs_positions, dtype=float).reshape(-1, 2)
    cache: dict[int, dict] = {}
    out = []
    for record in run.records:
        if record.frame not in cache:
            cache[record.frame] = positions(record.frame)
        xy = np.asarray(cache[record.frame][record.vehicle_id], dtype=float)[:2]
        out.append(float(np.min(np.linalg.norm(stations - xy, axis=1))))
    return np.array(out)


def source_positions(config: configs.AdaMapConfig):
    """`positions(frame)` from the run's sensor source's ground truth (no ray casting)."""
    from adamap.world.sources import open_source

    source = open_source(config.fleet.source, seed=config.town.seed, cavs=config.fleet.cavs, frames=config.fleet.frames,
                         town=config.town, lidar=config.lidar)

    def positions(frame: int) -> dict[int, tuple[float, float]]:
        truth = source.truth(frame)
        return {int(v): (float(c[0]), float(c[1])) for v, c in zip(truth.vehicle_ids, truth.centers)}

    return positions
