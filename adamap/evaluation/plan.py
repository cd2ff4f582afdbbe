"""Run points: one fleet configuration each, named so that equal points share one run folder.

The base point appears in every sweep (150 CAVs is a point of the CAV sweep, 200 kHz of the
bandwidth sweep, ...); it is run once and read by all of them.
"""

from __future__ import annotations

from dataclasses import dataclass

from adamap import config as configs
from adamap.evaluation.presets import Preset, Scenario

SWEEPS = ("cavs", "budget", "bandwidth", "distance", "seed")
"""The sweeps of results.json: CAV count, H (the Pareto boundary), bandwidth (kHz), vehicle-to-BS distance, seed."""


@dataclass(frozen=True)
class RunPoint:
    """One fleet run: a system at one operating point."""

    system: str
    cavs: int
    frames: int
    bandwidth_hz: float
    bs_position_m: tuple[float, float]
    budget_ms: float
    seed: int
    vehicles_per_process: int = 25

    @property
    def name(self) -> str:
        """Folder name under DIR/runs/, e.g. adamap-c150-f100-bw200k-bs0_0-h100-s0."""
        bs = "_".join(f"{v:g}" for v in self.bs_position_m)
        return (f"{self.system}-c{self.cavs}-f{self.frames}-bw{self.bandwidth_hz / 1e3:g}k-bs{bs}"
                f"-h{self.budget_ms:g}-s{self.seed}")

    def config(self, base: configs.AdaMapConfig, *, out_dir: str) -> configs.AdaMapConfig:
        """`base` with this point's settings; the town is made large enough for the fleet."""
        return configs.replace(
            base,
            fleet__policy=self.system, fleet__cavs=self.cavs, fleet__frames=self.frames, fleet__out_dir=out_dir,
            fleet__vehicles_per_process=self.vehicles_per_process, fleet__clock="lockstep",
            channel__bandwidth_hz=float(self.bandwidth_hz), channel__bs_positions=(tuple(map(float, self.bs_position_m)),),
            channel__seed=self.seed, town__seed=self.seed, control__latency_budget_ms=float(self.budget_ms),
            town__num_frames=max(base.town.num_frames, self.frames), town__num_cavs=max(base.town.num_cavs, self.cavs),
            town__num_vehicles=max(base.town.num_vehicles, self.cavs),
        )


@dataclass(frozen=True)
class Plan:
    """Every point of an evaluation: the base systems and, per sweep, (x, points) in order."""

    base: tuple[RunPoint, ...]
    sweeps: dict

    def points(self) -> list[RunPoint]:
        """Every distinct point, the base systems first."""
        seen: dict[RunPoint, None] = {point: None for point in self.base}
        for entries in self.sweeps.values():
            for _, points in entries:
                seen.update({point: None for point in points})
        return list(seen)


def _point(scenario: Scenario, preset: Preset, system: str, **changes) -> RunPoint:
    values = dict(system=system, cavs=scenario.cavs, frames=scenario.frames, bandwidth_hz=scenario.bandwidth_hz,
                  bs_position_m=tuple(scenario.bs_position_m), budget_ms=scenario.budget_ms, seed=scenario.seed,
                  vehicles_per_process=preset.vehicles_per_process)
    values.update(changes)
    return RunPoint(**values)


def cavs_values(preset: Preset, scenario: Scenario) -> list[int]:
    """The CAV counts of the CAV sweep: fractions of the base count, at least 1, distinct."""
    values = sorted({max(1, round(scenario.cavs * f)) for f in preset.cavs_fractions})
    return values


def make_plan(preset: Preset, scenario: Scenario) -> Plan:
    """The base systems and the sweeps (`SWEEPS`) of `preset` around `scenario`."""
    base = tuple(_point(scenario, preset, s) for s in preset.systems)
    sweeps = {
        "cavs": [(n, [_point(scenario, preset, s, cavs=n) for s in preset.cavs_systems]) for n in cavs_values(preset, scenario)],
        "budget": [(h, [_point(scenario, preset, s, budget_ms=h) for s in preset.budget_systems])
                   for h in sorted(set(preset.budgets_ms) | {scenario.budget_ms})],
        "bandwidth": [(round(scenario.bandwidth_hz * f / 1e3, 3),
                       [_point(scenario, preset, s, bandwidth_hz=scenario.bandwidth_hz * f) for s in preset.bandwidth_systems])
                      for f in preset.bandwidth_factors],
        "distance": [(offset, [_point(scenario, preset, s, bs_position_m=_moved(scenario.bs_position_m, offset))
                               for s in preset.distance_systems]) for offset in preset.bs_offsets_m],
        "seed": [(scenario.seed + k, [_point(scenario, preset, s, seed=scenario.seed + k) for s in preset.seed_systems])
                 for k in preset.seed_offsets],
    }
    return Plan(base=base, sweeps=sweeps)


def _moved(position, offset) -> tuple[float, float]:
    return (float(position[0]) + float(offset[0]), float(position[1]) + float(offset[1]))
