"""Launching a fleet: the router and emulator, the edge and the vehicle agents, and the clock.

Processes are started with subprocess before this process opens its own Zenoh session (never
fork after opening Zenoh). The launcher then waits for every vehicle's liveliness token, drives
the frames with the chosen clock, shows progress, stops everything cleanly at the end or on
Ctrl-C, and writes the run's summary from its records.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from adamap import keys
from adamap.clock import FleetClock
from adamap.config import AdaMapConfig, save_config
from adamap.schema import SCHEMA_VERSION
from adamap.records import (CONFIG, QUALITY, SUMMARY, join_diagnostics, new_run_dir, read_jsonl, read_records, summarize,
                            vehicle_diagnostics)
from adamap.testing.ports import free_port
from adamap.transport import Bus, transport_config

console = Console(stderr=True)


@dataclass
class FleetProcesses:
    """The subprocesses of a fleet, by role."""

    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    logs: dict[str, object] = field(default_factory=dict)
    retired: list = field(default_factory=list)
    """(name, return code) of processes that ended and were started again."""

    def start(self, name: str, args: list[str], run_dir: Path) -> subprocess.Popen:
        log = open(run_dir / f"{name}.out", "a")
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen([sys.executable, "-m", "launch", *args], stdout=log, stderr=subprocess.STDOUT,
                                env=env, start_new_session=True)
        self.procs[name], self.logs[name] = proc, log
        return proc

    def retire(self, name: str) -> None:
        """Forget an ended process of `name` (before starting it again); its log is closed."""
        proc = self.procs.pop(name, None)
        if proc is None:
            return
        if proc.poll() is None:
            raise RuntimeError(f"{name} is still running; kill it first")
        self.logs.pop(name).close()
        self.retired.append((name, proc.returncode))

    def failed(self) -> list[str]:
        return [name for name, p in self.procs.items() if p.poll() not in (None, 0)]

    def wait(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass

    def stop(self, *, grace_s: float = 10.0) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)  # a paused process (a fault test) must hear the SIGINT
                proc.send_signal(signal.SIGINT)
        self.wait(grace_s)
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for log in self.logs.values():
            if not log.closed:
                log.close()


def vehicle_groups(cav_ids: list[int], per_process: int) -> list[list[int]]:
    """CAV ids split into consecutive groups of at most `per_process`; 0: one group per CPU core."""
    if per_process <= 0:
        per_process = max(1, -(-len(cav_ids) // (os.cpu_count() or 1)))
    return [cav_ids[i : i + per_process] for i in range(0, len(cav_ids), per_process)]


def id_ranges(ids: list[int]) -> str:
    """[0, 1, 2, 5] -> '0-2,5'."""
    parts, start = [], None
    for i, value in enumerate(ids):
        if start is None:
            start = value
        if i + 1 == len(ids) or ids[i + 1] != value + 1:
            parts.append(f"{start}-{value}" if value != start else f"{start}")
            start = None
    return ",".join(parts)


def cav_ids_of(config: AdaMapConfig) -> list[int]:
    """The CAVs of the run: the first `fleet.cavs` CAVs of the source."""
    from adamap.world.sources import open_source

    source = open_source(config.fleet.source, seed=config.town.seed, cavs=config.fleet.cavs,
                         frames=config.fleet.frames, town=config.town, lidar=config.lidar)
    return list(source.cav_ids)[: config.fleet.cavs]


def machine_speed_ms(repeats: int = 3) -> float:
    """Thread CPU ms of a fixed piece of work (single-threaded numpy and plain Python), the least of `repeats`.

    The same work on the same machine takes the same thread time unless the machine itself runs
    slower (other work on its cores, a busier host): written beside a run's figures, it tells a
    slower machine from a heavier run.
    """
    values = np.random.default_rng(0).standard_normal(100_000)
    best = float("inf")
    for _ in range(repeats):
        start = time.thread_time()
        for _ in range(5):  # single-threaded numpy (no BLAS threads, which thread time would miss)
            np.tanh(np.sort(values) * 0.5).cumsum()
        table = {}
        for i in range(20_000):
            table[i % 977] = table.get(i % 977, 0) + i
        best = min(best, (time.thread_time() - start) * 1e3)
    return best


def run_fleet(config: AdaMapConfig, *, label: str = "fleet", view: bool = False, quiet: bool = False) -> Path:
    """Run a whole fleet to the end; returns its run folder (with summary.json)."""
    speed_before_ms = machine_speed_ms()
    fleet = Fleet.create(config, label=label)
    fleet.start_all(view=view)
    started = time.monotonic()
    interrupted, during = False, []
    try:
        with fleet.open_bus() as bus:
            _wait_for_fleet(bus, fleet.cav_ids, fleet.procs, quiet=quiet)
            during = _drive(bus, config, fleet.run_dir, fleet.procs, quiet=quiet)
    except KeyboardInterrupt:
        interrupted = True
        console.print("[yellow]interrupted: stopping the fleet[/yellow]")
    finally:
        fleet.procs.wait(30.0)
        fleet.procs.stop()
    return write_summary(fleet, wall_s=time.monotonic() - started, interrupted=interrupted,
                         machine_speed=(speed_before_ms, machine_speed_ms(), during))


def write_summary(fleet: "Fleet", *, wall_s: float, interrupted: bool = False, machine_speed=None) -> Path:
    """summary.json of a finished fleet, computed from its run folder; returns the run folder.

    `machine_speed` (before, after, during): `machine_speed_ms` taken as the fleet started and
    stopped, and between frames every SPEED_PROBE_FRAMES frames of a lock-step run (the list).
    """
    run_dir, config = fleet.run_dir, fleet.config
    summary = summarize(records_with_fidelity(run_dir), budget_ms=config.control.latency_budget_ms,
                        quality=read_jsonl(run_dir / QUALITY))
    summary.update({"wall_s": wall_s, "interrupted": interrupted, "run_dir": str(run_dir), "schema_version": SCHEMA_VERSION,
                    "processes": {name: p.returncode for name, p in fleet.procs.procs.items()}})
    if machine_speed is not None:
        before, after, during = machine_speed
        summary["machine_speed_ms"] = {"before": before, "after": after, "during": list(during),
                                       "during_median": float(np.median(during)) if during else None}
    summary["vehicle_diagnostics"] = _vehicle_diagnostics(run_dir)
    (run_dir / SUMMARY).write_text(json.dumps(summary, indent=2))
    return run_dir


@dataclass
class Fleet:
    """One fleet's processes by role, startable one by one so that a caller (a test) can drive
    faults: kill a role, start it again, run the clock itself.

    Roles: "emulator" (also the Zenoh router), "edge", "vehicles-{i}" (the CAVs of
    `groups[i]`), "viewer". Every process writes into `run_dir`.
    """

    config: AdaMapConfig
    run_dir: Path
    endpoint: str
    cav_ids: list[int]
    groups: list[list[int]]
    procs: FleetProcesses = field(default_factory=FleetProcesses)

    @classmethod
    def create(cls, config: AdaMapConfig, *, label: str = "fleet", run_dir: Path | None = None) -> "Fleet":
        """A fleet's plan: its run folder (with the resolved config), router endpoint and CAV groups."""
        run_dir = Path(run_dir) if run_dir else new_run_dir(config.fleet.out_dir, label=label)
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(config, run_dir / CONFIG)
        endpoint = f"tcp/127.0.0.1:{config.fleet.router_port or free_port()}"
        cav_ids = cav_ids_of(config)
        return cls(config, run_dir, endpoint, cav_ids, vehicle_groups(cav_ids, config.fleet.vehicles_per_process))

    def _common(self) -> list[str]:
        return ["--config", str(self.run_dir / CONFIG), "--run-dir", str(self.run_dir), "--clock", self.config.fleet.clock]

    def start(self, role: str, *, resume: bool = False, extra: list[str] | None = None) -> subprocess.Popen:
        """Start (or start again) the process of `role`; `resume`: an edge restores its map from the run folder."""
        if role == "emulator":
            args = ["emulator", "--listen", self.endpoint, *self._common()]
        elif role == "edge":
            args = ["edge", "--connect", self.endpoint, "--score", self.config.fleet.source, *self._common(),
                    *(["--resume"] if resume else [])]
        elif role.startswith("vehicles-"):
            group = self.groups[int(role.removeprefix("vehicles-"))]
            args = ["vehicle", "--connect", self.endpoint, "--vehicles", id_ranges(group), "--agent", role, *self._common()]
        elif role == "viewer":
            args = ["view", "--connect", self.endpoint, "--save", str(self.run_dir / "map.rrd")]
        else:
            raise ValueError(f"no fleet role {role!r}")
        self.procs.retire(role)
        return self.procs.start(role, [*args, *(extra or [])], self.run_dir)

    def start_all(self, *, view: bool = False) -> None:
        """The router and emulator, the edge and every vehicle agent (and the viewer)."""
        for role in ["emulator", "edge", *self.vehicle_roles(), *(["viewer"] if view else [])]:
            self.start(role)

    def vehicle_roles(self) -> list[str]:
        return [f"vehicles-{i}" for i in range(len(self.groups))]

    def kill(self, role: str, *, sig: int = signal.SIGKILL) -> None:
        """Send `sig` (default: kill outright) to the process of `role`; waits for it to end unless it is a pause."""
        proc = self.procs.procs[role]
        proc.send_signal(sig)
        if sig in (signal.SIGKILL, signal.SIGTERM, signal.SIGINT):
            proc.wait(timeout=30)

    def open_bus(self) -> Bus:
        """A client session on the fleet's router (open it only after every process was started)."""
        return Bus(transport_config(connect=(self.endpoint,), base=self.config.transport))

    def wait_ready(self, bus: Bus, *, cav_ids: list[int] | None = None, timeout_s: float = 300.0) -> None:
        """Until the edge and the vehicles `cav_ids` (default: all) hold their liveliness tokens."""
        _wait_for_fleet(bus, self.cav_ids if cav_ids is None else cav_ids, self.procs, quiet=True, timeout_s=timeout_s)

    def close(self, *, grace_s: float = 10.0) -> None:
        """Stop every process still running (SIGINT, then kill) and close the logs."""
        self.procs.stop(grace_s=grace_s)


def _wait_for_fleet(bus: Bus, cav_ids: list[int], procs: FleetProcesses, *, quiet: bool, timeout_s: float = 300.0) -> None:
    presence = bus.watch_presence(keys.all_vehicle_presence())
    edge = bus.watch_presence(keys.edge_presence(0))
    live: set[int] = set()
    edge_up = False
    end = time.monotonic() + timeout_s
    with Progress(TextColumn("waiting for vehicles"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, disable=quiet, transient=True) as progress:
        task = progress.add_task("vehicles", total=len(cav_ids))
        while not (live >= set(cav_ids) and edge_up):
            if time.monotonic() > end:
                raise RuntimeError(f"only {len(live)} of {len(cav_ids)} vehicles came up in {timeout_s:.0f} s")
            failed = procs.failed()
            if failed:
                raise RuntimeError(f"processes failed at start: {', '.join(failed)} (see their .out files)")
            for item in presence.drain():
                try:
                    vid = keys.vehicle_id_of(item.key)
                except ValueError:
                    continue  # a token on a malformed key is no vehicle (the edge refuses it)
                (live.discard if item.deleted else live.add)(vid)
            edge_up = edge_up or any(not item.deleted for item in edge.drain())
            progress.update(task, completed=len(live & set(cav_ids)))
            time.sleep(0.05)


SPEED_PROBE_FRAMES = 10
"""A lock-step fleet measures `machine_speed_ms` after every this many frames' map updates, before
the next tick: the agents have done the frame's timed work then (what is left is off the latency
path: a tracking frame's detector, scoring), so the probe mostly sees the host."""


def _drive(bus: Bus, config: AdaMapConfig, run_dir: Path, procs: FleetProcesses, *, quiet: bool) -> list[float]:
    """Tick every frame (lock-step: after the last frame's map update, or a deadline); the machine-speed probes."""
    probes: list[float] = []
    clock = FleetClock(bus, run_id=run_dir.name, rate_hz=config.town.rate_hz, mode=config.fleet.clock)
    deadline_s = config.fleet.tick_deadline_ms / 1e3
    time.sleep(0.3)  # let every subscription settle
    clock.start()
    with Progress(TextColumn("frame"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[status]}"),
                  TimeElapsedColumn(), console=console, disable=quiet) as progress:
        task = progress.add_task("frames", total=config.fleet.frames, status="")
        for frame in range(config.fleet.frames):
            if config.fleet.clock == "realtime":
                clock.wait_until(frame)
                clock.tick(frame)
            else:
                clock.tick(frame)
                if not clock.wait_update(frame, deadline_s=deadline_s * 1.5):
                    console.print(f"[yellow]frame {frame}: no map update within the deadline[/yellow]")
                    if procs.failed():
                        raise RuntimeError(f"processes failed: {', '.join(procs.failed())}")
                elif frame % SPEED_PROBE_FRAMES == SPEED_PROBE_FRAMES - 1:
                    probes.append(machine_speed_ms(repeats=2))
            p99 = clock.stats.p99_ms()
            mean_bytes = (sum(clock.stats.bytes_per_frame) / len(clock.stats.bytes_per_frame)) if clock.stats.bytes_per_frame else 0
            progress.update(task, completed=frame + 1,
                            status=f"p99 {p99:.1f} ms, {mean_bytes / 1024:.1f} kB/frame" if p99 is not None else "")
        if config.fleet.clock == "realtime":
            clock.wait_until(config.fleet.frames + 5)
        else:
            clock.wait_update(config.fleet.frames - 1, deadline_s=deadline_s)
    clock.stop()
    return probes


def records_with_fidelity(run_dir: Path) -> list:
    """The run's latency records, each with what its vehicle measured on board (CD, stage times)."""
    return join_diagnostics(read_records(run_dir), vehicle_diagnostics(run_dir))


def _vehicle_diagnostics(run_dir: Path) -> dict:
    rows = vehicle_diagnostics(run_dir)
    return {"rows": len(rows), "objects_detected": sum(r.get("objects_detected", 0) for r in rows)}


