"""Commands of the foundation: the wire schema benchmark."""

from __future__ import annotations

import json
import time

import numpy as np
import typer


def register(app: typer.Typer, bench: typer.Typer) -> None:
    bench.command("schema")(bench_schema)


def bench_schema(
    objects: int = typer.Option(20, "--objects", min=0, max=1024, help="Objects per report."),
    reports: int = typer.Option(200, "--reports", min=1, help="Reports to encode and decode."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Encode and decode VehicleReports: bytes per report and microseconds per message."""
    from adamap.testing.messages import sample_report

    rng = np.random.default_rng(0)
    encoded = [sample_report(rng, objects=objects).encode() for _ in range(reports)]
    from adamap.schema import VehicleReport

    start, start_cpu = time.perf_counter(), time.thread_time()
    for payload in encoded:
        VehicleReport.decode(payload)
    decode_us = (time.perf_counter() - start) / reports * 1e6
    decode_cpu_us = (time.thread_time() - start_cpu) / reports * 1e6
    result = {
        "objects_per_report": objects,
        "bytes_per_report_mean": float(np.mean([len(p) for p in encoded])),
        "decode_us_per_report": decode_us,
        "decode_cpu_us_per_report": decode_cpu_us,
    }
    typer.echo(json.dumps(result) if json_out else "\n".join(f"{k}: {v:.1f}" for k, v in result.items()))
