"""The summary table of a run, computed from its run folder."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from adamap.records import SUMMARY


def _fmt(value, unit: str = "", digits: int = 1) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}{unit}"


def print_summary(run_dir: Path, *, json_out: bool = False) -> dict:
    summary = json.loads((Path(run_dir) / SUMMARY).read_text())
    if json_out:
        typer.echo(json.dumps(summary, indent=2))
        return summary
    latency = summary.get("latency_ms", {})
    table = Table(title=f"adamap run {Path(run_dir).name}", show_header=True)
    table.add_column("figure")
    table.add_column("value", justify="right")
    rows = [
        ("CAVs x frames (records)", f"{summary.get('cavs', 0)} x {summary.get('frames', 0)} ({summary.get('records', 0)})"),
        ("end-to-end latency p50", _fmt(latency.get("p50"), " ms")),
        ("end-to-end latency p90", _fmt(latency.get("p90"), " ms")),
        ("end-to-end latency p99", _fmt(latency.get("p99"), " ms")),
        (f"share within {summary.get('budget_ms', 100):.0f} ms", _fmt(100 * summary["within_h"], " %") if "within_h" in summary else "-"),
        ("mean bytes per CAV per frame", _fmt(summary.get("bytes_per_cav_frame_mean"), " B", 0)),
        ("... of which shapes (point-cloud payload)", _fmt(summary.get("shape_bytes_per_cav_frame_mean"), " B", 0)),
        ("mean reconstruction CD", _fmt((summary.get("loss") or {}).get("cd_m_mean"), " m", 4)),
        ("map shapes' CD to the true surfaces", _fmt(summary.get("map_shape_cd_m_mean"), " m", 4)),
        ("selected share of detected objects", _fmt(100 * summary["selected_share"], " %") if summary.get("selected_share") is not None else "-"),
        ("RF histogram", " ".join(f"{k}:{v}" for k, v in (summary.get("rf_histogram") or {}).items()) or "-"),
        ("map completeness", _fmt(100 * summary["map_completeness"], " %") if summary.get("map_completeness") is not None else "-"),
        ("reports lost", str(summary.get("lost", 0))),
        ("wall time", _fmt(summary.get("wall_s"), " s")),
    ]
    for name, value in rows:
        table.add_row(name, value)
    Console().print(table)
    typer.echo(f"run folder: {run_dir}")
    return summary
