"""Running a point, or finding it already run (resume).

A point's run folders live under DIR/runs/<point name>/. A point is complete when one of its
folders holds a summary.json of an uninterrupted run with records made with this wire schema
(`SCHEMA_VERSION`: what a report costs on the radio), and a config.toml equal to the point's
config (apart from where runs are written and the router's port). A complete point
is never run again; an incomplete folder (a crash, Ctrl-C) is left in place and a fresh one is run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from adamap import config as configs
from adamap.evaluation.plan import RunPoint
from adamap.records import CONFIG, SUMMARY
from adamap.schema import SCHEMA_VERSION

FleetRunner = Callable[..., Path]
"""`run_fleet(config, *, label, quiet) -> run folder`: launch.fleet.run_fleet or a test double."""

VOLATILE = {"fleet": ("out_dir", "router_port")}
"""Config fields that do not change what a run computes."""


def comparable(config: configs.AdaMapConfig) -> dict:
    """The config as plain values without the fields in VOLATILE."""
    data = configs.to_dict(config)
    for section, names in VOLATILE.items():
        for name in names:
            data.get(section, {}).pop(name, None)
    return data


def is_complete(run_dir: Path, config: configs.AdaMapConfig) -> bool:
    """True when `run_dir` finished a run of `config` (see the module doc)."""
    summary_path, config_path = Path(run_dir) / SUMMARY, Path(run_dir) / CONFIG
    if not (summary_path.exists() and config_path.exists()):
        return False
    try:
        summary = json.loads(summary_path.read_text())
        saved = configs.load_config(config_path)
    except (json.JSONDecodeError, configs.ConfigError, OSError):
        return False
    finished = summary.get("records", 0) > 0 and not summary.get("interrupted", False) \
        and summary.get("schema_version") == SCHEMA_VERSION
    return finished and comparable(saved) == comparable(config)


def complete_run(point_dir: Path, config: configs.AdaMapConfig) -> Path | None:
    """The newest complete run folder of `config` under `point_dir`, if any."""
    if not Path(point_dir).is_dir():
        return None
    for run_dir in sorted((p for p in Path(point_dir).iterdir() if p.is_dir()), reverse=True):
        if is_complete(run_dir, config):
            return run_dir
    return None


def ensure_run(point: RunPoint, *, base: configs.AdaMapConfig, runs_dir: Path, runner: FleetRunner,
               quiet: bool = True) -> tuple[Path, bool]:
    """The run folder of `point` and whether it was reused; runs the fleet when not complete."""
    point_dir = Path(runs_dir) / point.name
    config = point.config(base, out_dir=str(point_dir))
    found = complete_run(point_dir, config)
    if found is not None:
        return found, True
    run_dir = Path(runner(config, label=point.system, quiet=quiet))
    if not is_complete(run_dir, config):
        summary = run_dir / SUMMARY
        interrupted = summary.exists() and json.loads(summary.read_text()).get("interrupted")
        raise RuntimeError(f"the run of {point.name} was {'interrupted' if interrupted else 'not complete'} (see {run_dir})")
    return run_dir, False
