"""The evaluation presets: which systems run at the base point, and which sweeps run around it.

The base point is the paper's scenario (150 CAVs, 60 frames, 200 kHz, base station in the
centre, H = 100 ms). Sweeps are given relative to the base, so that `--cavs`, `--bandwidth-khz`
and `--bs-position` move the whole evaluation: the CAV sweep is a fraction of the base CAVs
(50, 100, 150 of 150), the bandwidth sweep a factor of the base bandwidth (200, 300 kHz), the
moved-BS sweep offsets of the base station from the base position, the seed sweep offsets of the
base seed. Loss and latency against the vehicle-to-BS distance come from the base point itself,
its CAV-frames binned by distance (`distance_bins_m`).
"""

from __future__ import annotations

from dataclasses import dataclass

ALL_SYSTEMS = ("adamap", "adamap-lite", "adamap-reuse", "vips", "where2comm",
               "no-represent", "no-select", "no-track", "no-adapt")
"""Every system results.json may name, in the order of the report."""

BASELINES = ("adamap", "adamap-lite", "vips", "where2comm")
"""The systems of the paper's sweeps (Figs. of scalability and adaptability)."""

ABLATIONS = ("adamap", "no-represent", "no-select", "no-track", "no-adapt")
"""AdaMap beside its ablations (Sec. 6.5)."""

TARGET_SYSTEMS = ("adamap", "adamap-reuse", "vips", "where2comm")
"""The systems the targets compare (AdaMap's latency; its bytes against VIPS and Where2comm,
AdaMap-Reuse's against AdaMap): run at every point of the sweeps that change the scenario, since
the targets must hold wherever the scenario goes, not at the base point alone."""


@dataclass(frozen=True)
class Preset:
    """What one evaluation runs. Sweeps map a value to the systems run at it."""

    name: str
    cavs: int
    """CAVs of the base point."""
    frames: int
    """Frames of every run."""
    systems: tuple[str, ...] = ALL_SYSTEMS
    """Systems run at the base point (the overall comparison, transmission size, ablations)."""
    cavs_fractions: tuple[float, ...] = (1 / 3, 2 / 3, 1.0)
    cavs_systems: tuple[str, ...] = BASELINES + ("adamap-reuse",)
    budgets_ms: tuple[float, ...] = (60.0, 80.0, 100.0, 150.0, 300.0)
    """H of the Pareto sweep (AdaMap only)."""
    budget_systems: tuple[str, ...] = ("adamap",)
    bandwidth_factors: tuple[float, ...] = (1.0, 1.5)
    bandwidth_systems: tuple[str, ...] = BASELINES
    bs_offsets_m: tuple[tuple[float, float], ...] = ((0.0, 0.0), (100.0, 0.0), (200.0, 0.0))
    """Base-station offsets from the base position of the moved-BS sweep (the targets must hold
    wherever the base station stands)."""
    distance_systems: tuple[str, ...] = TARGET_SYSTEMS
    distance_bins_m: tuple[float, ...] = (0.0, 50.0, 100.0, 150.0, 200.0)
    """Lower edges of the vehicle-to-BS distance bins (the last one open): the base point's CAV-frames
    of `binned_systems`, binned by their CAV's distance to the base station (`bs_distance` in
    results.json), give loss and latency against the distance without more fleets."""
    binned_systems: tuple[str, ...] = BASELINES
    seed_offsets: tuple[int, ...] = (0, 1, 2)
    """Seeds of the seed sweep, as offsets from the base seed (town, traffic and channel all change)."""
    seed_systems: tuple[str, ...] = TARGET_SYSTEMS
    localization_cavs: int = 10
    """CAVs x frames of scans the localization bench (Table 1, localization-error CDF) runs."""
    localization_frames: int = 30
    vehicles_per_process: int = 0
    """CAVs hosted per vehicle-agent process (0: one process per CPU core)."""
    representation_emd: bool = False
    """Also solve the exact EMD in the held-out representation bench (slow)."""
    jobs: int = 1
    """Fleets run side by side (compute is thread CPU time, but fleets side by side still slow each
    other's work through the shared caches: the paper preset runs one at a time)."""


@dataclass(frozen=True)
class Overrides:
    """What the command line changes of a preset (None: the preset's own)."""

    cavs: int | None = None
    frames: int | None = None
    bandwidth_khz: float | None = None
    bs_position: tuple[float, float] | None = None
    seed: int | None = None


PRESETS: dict[str, Preset] = {
    "paper": Preset(name="paper", cavs=150, frames=60),
    "quick": Preset(
        name="quick", cavs=4, frames=6,
        cavs_fractions=(0.5, 1.0), cavs_systems=("adamap",),
        budgets_ms=(50.0, 100.0), budget_systems=("adamap",),
        bandwidth_factors=(1.0, 1.5), bandwidth_systems=("adamap",),
        bs_offsets_m=((0.0, 0.0), (150.0, 0.0)), distance_systems=("adamap",), seed_offsets=(0, 1), seed_systems=("adamap",),
        localization_cavs=2, localization_frames=4, vehicles_per_process=10, jobs=2,
    ),
}
"""The presets by name: `paper` (hours; resumable) and `quick` (CI, a few minutes). The paper
preset runs 60 frames (6 s of traffic, 9,000 CAV-frames a point at 150 CAVs, so that the p99
rests on 90 of them): its 43 fleets take about three hours on a 2-core machine, and a
run stopped part way resumes where it stopped; `--frames` sets any other length."""


@dataclass(frozen=True)
class Scenario:
    """The resolved base point of an evaluation (a preset with the overrides applied)."""

    cavs: int
    frames: int
    bandwidth_hz: float = 200e3
    bs_position_m: tuple[float, float] = (0.0, 0.0)
    budget_ms: float = 100.0
    seed: int = 0


def scenario_of(preset: Preset, overrides: Overrides, *, bandwidth_hz: float, bs_position_m, budget_ms: float,
                seed: int) -> Scenario:
    """The base point: the preset's size with the overrides, over the config's channel defaults."""
    return Scenario(
        cavs=overrides.cavs or preset.cavs,
        frames=overrides.frames or preset.frames,
        bandwidth_hz=overrides.bandwidth_khz * 1e3 if overrides.bandwidth_khz else bandwidth_hz,
        bs_position_m=tuple(overrides.bs_position) if overrides.bs_position else tuple(bs_position_m),
        budget_ms=budget_ms,
        seed=overrides.seed if overrides.seed is not None else seed,
    )
