"""End to end: the quick preset through the CLI, with the real fleet, checked through what it wrote."""

import json
import subprocess
import sys

import pytest

from adamap.evaluation.metrics import METRIC_KEYS
from adamap.evaluation.presets import ALL_SYSTEMS

pytestmark = pytest.mark.slow

CLI = ("import typer; from launch import cmd_evaluate; app = typer.Typer(); app.callback()(lambda: None); "
       "cmd_evaluate.register(app); app()")
"""The evaluate command on an app of its own, so that the test does not depend on launch.cli's registrations."""


def test_quick_preset_writes_results_and_report(tmp_path):
    out = tmp_path / "eval"
    result = subprocess.run([sys.executable, "-c", CLI, "evaluate", "--preset", "quick", "--out", str(out)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert set(results["systems"]) == set(ALL_SYSTEMS)
    for metrics in results["systems"].values():
        assert set(METRIC_KEYS) <= set(metrics) and metrics["latency_ms"]["p99"] is not None
    for sweep in ("cavs", "budget", "bandwidth", "distance", "seed"):
        entries = results["sweeps"][sweep]
        assert len(entries) >= 2 and all(entry["systems"] and entry["x"] is not None for entry in entries)
    binned = results["sweeps"]["bs_distance"]  # (the base point's CAV-frames by distance: every CAV-frame in one bin)
    assert binned and sum(row["systems"]["adamap"]["records"] for row in binned if "adamap" in row["systems"]) == \
        results["systems"]["adamap"]["records"]
    html = (out / "report.html").read_text()
    images = [part.split("'")[0] for part in html.split("<img src='")[1:]]
    assert len(images) >= 12 and all((out / name).is_file() for name in images)
    assert all((out / "runs" / name).is_dir() for name in results["meta"]["computed"])
