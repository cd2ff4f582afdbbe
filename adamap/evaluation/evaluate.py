"""Run an evaluation: every point of a preset through the fleet runner (or resumed), then
results.json and report.html from the run folders."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from adamap import config as configs
from adamap.evaluation import metrics as m
from adamap.evaluation.plan import Plan, RunPoint, make_plan
from adamap.evaluation.presets import Overrides, Preset, scenario_of
from adamap.evaluation.runs import FleetRunner, ensure_run

RESULTS = "results.json"
REPORT = "report.html"


@dataclass
class EvaluationResult:
    """What an evaluation wrote and how its runs went."""

    out_dir: Path
    results_path: Path
    report_path: Path
    run_dirs: dict[str, Path] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)
    computed: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0


def run_points(points: list[RunPoint], *, base: configs.AdaMapConfig, runs_dir: Path, runner: FleetRunner,
               console: Console, result: EvaluationResult, quiet: bool = True, jobs: int = 1) -> None:
    """Run (or resume) every point, `jobs` fleets at a time, with a progress bar across them.

    A failed run is kept in `result.failed` and the others go on. Fleets may run side by side:
    each measures its agents' compute in thread CPU time, so they do not inflate each other's
    latencies (only the wall time).
    """
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.fields[status]}"))
    with Progress(*columns, console=console) as progress, ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        task = progress.add_task("evaluation runs", total=len(points), status="")
        running: set[str] = set()

        def one(point: RunPoint) -> None:
            running.add(point.name)
            progress.update(task, status=f"running {', '.join(sorted(running))}")
            try:
                run_dir, reused = ensure_run(point, base=base, runs_dir=runs_dir, runner=runner, quiet=quiet)
            except Exception as error:  # one failed run must not lose the others
                result.failed[point.name] = f"{type(error).__name__}: {error}"
                console.print(f"[red]{point.name} failed: {error}[/red]")
            else:
                result.run_dirs[point.name] = run_dir
                (result.reused if reused else result.computed).append(point.name)
            finally:
                running.discard(point.name)
                progress.advance(task)

        if jobs <= 1:  # in this thread, so that Ctrl-C reaches the fleet, which stops cleanly
            for point in points:
                one(point)
                _stop_if_interrupted(result)
        else:
            futures = [pool.submit(one, point) for point in points]
            try:
                for future in futures:
                    future.result()
                    _stop_if_interrupted(result)
            except KeyboardInterrupt:  # the running fleets finish (they stay resumable); the rest never start
                for future in futures:
                    future.cancel()
                raise
        progress.update(task, status="done")


def _stop_if_interrupted(result: EvaluationResult) -> None:
    """Ctrl-C reaches the fleet, which stops and marks its run interrupted: stop the evaluation too."""
    if any("interrupted" in reason for reason in result.failed.values()):
        raise KeyboardInterrupt


class Runs:
    """The read run folders, by point; each read once."""

    def __init__(self, run_dirs: dict[str, Path]):
        self.run_dirs = run_dirs
        self._data: dict[str, m.RunData] = {}
        self._metrics: dict[str, dict] = {}

    def data(self, point: RunPoint) -> m.RunData | None:
        if point.name not in self.run_dirs:
            return None
        if point.name not in self._data:
            self._data[point.name] = m.load_run(self.run_dirs[point.name])
        return self._data[point.name]

    def metrics(self, point: RunPoint) -> dict | None:
        if point.name not in self._metrics and self.data(point) is not None:
            self._metrics[point.name] = m.system_metrics(self.data(point))
        return self._metrics.get(point.name)


def mean_distance_m(run: m.RunData, positions=None) -> float | None:
    """Mean horizontal CAV-to-base-station distance over the run's records."""
    if not run.records:
        return None
    distances = m.distances_m(run, positions or m.source_positions(run.config))
    return float(np.mean(distances))


def binned_by_distance(plan: Plan, runs: Runs, *, edges_m, systems, positions=None) -> list[dict]:
    """The base point's runs of `systems`, their CAV-frames binned by the CAV's distance to its
    nearest base station (lower edges `edges_m`, the last bin open): one row per bin with records,
    {"x": the mean distance of its CAV-frames, "bin_m": [low, high or None], "systems": {NAME:
    METRICS of the bin's CAV-frames}} (no map completeness: the map is the whole run's)."""
    runs_of = {p.system: runs.data(p) for p in plan.base if p.system in systems and runs.data(p) is not None}
    distances = {name: m.distances_m(run, positions or m.source_positions(run.config)) for name, run in runs_of.items()}
    rows = []
    for low, high in zip(edges_m, [*edges_m[1:], math.inf]):
        found, inside_m = {}, []
        for name, run in runs_of.items():
            inside = (distances[name] >= low) & (distances[name] < high)
            if inside.any():
                subset = dataclasses.replace(run, records=[r for r, keep in zip(run.records, inside.tolist()) if keep], quality=[])
                found[name] = m.system_metrics(subset)
                inside_m.extend(distances[name][inside].tolist())
        if found:
            rows.append({"x": float(np.mean(inside_m)), "bin_m": [float(low), None if math.isinf(high) else float(high)],
                         "systems": found})
    return rows


def results_of(plan: Plan, runs: Runs, *, positions=None, distance_bins_m=(), binned_systems=()) -> dict:
    """results.json: {"systems": {NAME: METRICS}, "sweeps": {SWEEP: [{"x", "systems"}]}}; with
    `distance_bins_m`, the sweep `bs_distance` bins the base point's CAV-frames of `binned_systems`
    by distance (`binned_by_distance`)."""
    systems = {p.system: runs.metrics(p) for p in plan.base if runs.metrics(p) is not None}
    sweeps = {}
    for sweep, entries in plan.sweeps.items():
        rows = []
        for x, points in entries:
            found = {p.system: runs.metrics(p) for p in points if runs.metrics(p) is not None}
            row = {"x": x, "systems": found}
            if sweep == "distance":
                first = next((runs.data(p) for p in points if runs.data(p) is not None), None)
                row["bs_offset_m"] = list(x)
                row["bs_position_m"] = list(points[0].bs_position_m)
                row["x"] = mean_distance_m(first, positions) if first is not None else None
            rows.append(row)
        sweeps[sweep] = rows
    if distance_bins_m:
        sweeps["bs_distance"] = binned_by_distance(plan, runs, edges_m=distance_bins_m, systems=binned_systems, positions=positions)
    return {"systems": systems, "sweeps": sweeps}


def evaluate(preset: Preset, *, out_dir: str | Path, runner: FleetRunner, overrides: Overrides = Overrides(),
             base: configs.AdaMapConfig | None = None, console: Console | None = None, benches: bool = True,
             positions=None, jobs: int | None = None) -> EvaluationResult:
    """Run `preset` (with `overrides`) into `out_dir`: runs/, results.json, report.html and its PNGs."""
    from adamap.evaluation.build_report import build_report

    started = time.monotonic()
    console = console or Console(stderr=True)
    base = base or configs.AdaMapConfig()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = scenario_of(preset, overrides, bandwidth_hz=base.channel.bandwidth_hz,
                           bs_position_m=base.channel.bs_positions[0], budget_ms=base.control.latency_budget_ms,
                           seed=base.town.seed)
    plan = make_plan(preset, scenario)
    result = EvaluationResult(out_dir=out_dir, results_path=out_dir / RESULTS, report_path=out_dir / REPORT)
    run_points(plan.points(), base=base, runs_dir=out_dir / "runs", runner=runner, console=console, result=result,
               jobs=jobs or preset.jobs)
    runs = Runs(result.run_dirs)
    results = results_of(plan, runs, positions=positions, distance_bins_m=preset.distance_bins_m,
                         binned_systems=preset.binned_systems)
    results["meta"] = {"preset": preset.name, "scenario": scenario.__dict__, "failed": result.failed,
                       "computed": result.computed, "reused": result.reused}
    build_report(results, plan=plan, runs=runs, preset=preset, scenario=scenario, base=base, out_dir=out_dir,
                 benches=benches, console=console)
    result.wall_s = time.monotonic() - started
    results["meta"]["wall_s"] = result.wall_s
    result.results_path.write_text(json.dumps(results, indent=2, default=_plain))
    return result


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, set)):
        return list(value)
    raise TypeError(type(value).__name__)
