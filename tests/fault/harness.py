"""Fault-test kit: a small real fleet (separate processes over a loopback Zenoh router) whose
lock-step clock the test drives itself, so that it can break things between frames.

Every fleet is stopped in a `finally` (SIGINT, then kill); every session is closed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adamap import config as configs
from adamap.clock import FleetClock
from adamap.edge import published_state
from adamap.records import read_jsonl
from adamap.schema import MapUpdate
from adamap.viewer import MAP_UPDATES, read_map_updates
from launch.fleet import Fleet

DEADLINE_MS = 3000.0
"""The edge's wait for a frame's reports in these tests (the default is 30 s)."""


def shipped_weights() -> Path:
    """The VAE weights the fleet runs with: the ones shipped with adamap."""
    from adamap.representation.runtime import DEFAULT_WEIGHTS

    return DEFAULT_WEIGHTS


def fault_config(out_dir: Path, weights: Path, *, cavs: int = 3, frames: int = 6, per_process: int = 2, **changes) -> configs.AdaMapConfig:
    """A small lock-step fleet: AdaMap-Lite on the town, a short deadline, the given changes
    (`section__field=value`)."""
    base = configs.replace(
        configs.AdaMapConfig(), representation__weights=str(weights), fleet__policy="adamap-lite",
        fleet__cavs=cavs, fleet__frames=frames, fleet__vehicles_per_process=per_process,
        fleet__tick_deadline_ms=DEADLINE_MS, fleet__out_dir=str(out_dir),
        town__num_frames=max(frames, configs.AdaMapConfig().town.num_frames),
    )
    return configs.replace(base, **changes) if changes else base


@dataclass
class Drive:
    """What the test's clock saw: per frame, whether the map update came and the wall time."""

    updated: dict[int, bool] = field(default_factory=dict)
    wall_s: dict[int, float] = field(default_factory=dict)


@contextlib.contextmanager
def running_fleet(config: configs.AdaMapConfig, *, label: str, also=None):
    """Start a fleet, wait until it is up, yield (fleet, bus, clock); stop everything at the end.

    `also(fleet)` may start more processes (before this process opens Zenoh) and returns them;
    they are stopped at the end too.
    """
    fleet = Fleet.create(config, label=label)
    bus, others = None, []
    try:
        fleet.start_all()
        if also is not None:
            others = also(fleet)
        bus = fleet.open_bus()
        fleet.wait_ready(bus, timeout_s=240.0)
        clock = FleetClock(bus, run_id=fleet.run_dir.name, rate_hz=config.town.rate_hz, mode="lockstep")
        time.sleep(0.3)  # let every subscription settle
        yield fleet, bus, clock
        clock.stop()
        fleet.procs.wait(30.0)
    finally:
        if bus is not None:
            bus.close()
        for proc in others:
            stop_process(proc)
        fleet.close()


def stop_process(proc, *, grace_s: float = 5.0) -> None:
    """SIGINT, then kill; waits for the end."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def drive(clock: FleetClock, frames, *, before=None, deadline_s: float = DEADLINE_MS / 1e3 * 1.5) -> Drive:
    """Tick each frame and wait for its map update; `before(frame)` runs before each tick."""
    seen = Drive()
    for frame in frames:
        if before is not None:
            before(frame)
        start = time.monotonic()
        clock.tick(frame)
        seen.updated[frame] = clock.wait_update(frame, deadline_s=deadline_s)
        seen.wall_s[frame] = time.monotonic() - start
    return seen


def map_by_frame(run_dir: Path) -> dict[int, dict]:
    """The published map after each frame's updates: {frame: {object_id: (center, label, state)}}."""
    updates = [MapUpdate.decode(p) for p in read_map_updates(Path(run_dir) / MAP_UPDATES)]
    out = {}
    for frame in sorted({u.frame for u in updates}):
        state = published_state([u for u in updates if u.frame <= frame])
        out[frame] = {o.object_id: (np.round(np.asarray(o.center_m, float), 3).tolist(), o.label, o.state) for o in state.objects()}
    return out


def refused(run_dir: Path) -> list[dict]:
    return read_jsonl(Path(run_dir) / "refused.jsonl")


def edge_frames(run_dir: Path) -> list[dict]:
    return read_jsonl(Path(run_dir) / "edge-frames.jsonl")


def log_text(run_dir: Path, role: str) -> str:
    path = Path(run_dir) / f"{role}.out"
    return path.read_text() if path.exists() else ""


def with_changes(config, **changes):
    return dataclasses.replace(config) if not changes else configs.replace(config, **changes)
