"""The control plane's decision-time benchmark (`adamap bench control`): selection and RF
optimisation on CAV scenes of the built-in town or a grid town."""

from __future__ import annotations

import time

import numpy as np

from adamap.config import ControlConfig, LidarConfig
from adamap.control.agd import optimise_rf
from adamap.control.latency import LatencyBudget
from adamap.control.rate import RatePredictor
from adamap.control.selection import select_objects
from adamap.control.synthetic import TownScene, grid_town, synthetic_profile
from adamap.control.visibility import ObjectBoxes, predict_points


def town_scene(*, seed: int = 0, frame: int = 20) -> TownScene:
    """The built-in town's vehicles at `frame` as a scene: every vehicle a CAV, LiDARs on their roofs."""
    from adamap.world.sources import open_source

    source = open_source("town", seed=seed, frames=frame + 1)
    truth = source.truth(frame)
    lidar = np.array([source.world_from_lidar(int(v), frame)[:3, 3] for v in truth.vehicle_ids])
    return TownScene(boxes=ObjectBoxes(truth.centers, truth.sizes, truth.yaws), lidar_m=lidar,
                     cav_ids=np.arange(len(truth.vehicle_ids)))


def measure_decisions(*, objects: int, trials: int, vehicles: int = 150, seed: int = 0, scene: str = "town") -> dict:
    """Time `select_objects` and `optimise_rf` on CAV scenes of the built-in town (or a grid town)."""
    rng = np.random.default_rng(seed)
    if scene == "town":
        town = town_scene(seed=seed)
    else:
        town = grid_town(vehicles=max(vehicles, 150), cavs=150, size_m=400.0, seed=seed)
    viewers = {int(vehicle_id): town.lidar_m[vehicle_id] for vehicle_id in town.cav_ids}
    profile, profile_name = _profile(seed)
    control, lidar = ControlConfig(), LidarConfig()
    times = {part: {"wall": [], "cpu": []} for part in ("select", "optimise", "total")}
    counts, selected = [], []
    for _ in range(trials):
        ego = int(rng.integers(len(town.cav_ids)))
        detected, num_points = _detected(town, ego, objects, lidar)
        predictor = RatePredictor(control)
        predictor.observe_rate(float(rng.uniform(300e3, 1.5e6)))
        budget = LatencyBudget(other_ms=float(rng.uniform(10.0, 25.0)))
        clock = _Clock()
        result = select_objects(ego_id=ego, objects=detected, viewers=viewers, occluders=town.boxes, config=control, lidar=lidar)
        clock.lap(times["select"])
        optimise_rf(num_points=num_points[result.keep], budget=budget, rates=predictor, profile=profile, config=control, rng=rng)
        clock.lap(times["optimise"])
        clock.total(times["total"])
        counts.append(len(num_points)), selected.append(int(result.keep.sum()))
    summary = {part: _percentiles(values) for part, values in times.items()}
    return {
        "trials": trials,
        "scene": (f"built-in town (seed {seed}), {len(town.boxes)} vehicles, all CAVs" if scene == "town"
                  else f"synthetic grid town, {len(town.boxes)} vehicles of which 150 CAVs, 400 m"),
        "profile": profile_name,
        "mean_objects": float(np.mean(counts)),
        "mean_selected": float(np.mean(selected)),
        **summary,
    }


def _profile(seed: int):
    """The shipped profile D when there is one, else the synthetic stand-in (said in the output)."""
    try:
        from adamap.representation.profile import load_profile

        return load_profile(), "shipped profile"
    except (ImportError, OSError):
        return synthetic_profile(seed=seed), "synthetic profile (no shipped profile found)"


def _detected(town, ego: int, limit: int, lidar: LidarConfig):
    """The ego's detected objects: the nearest vehicles it is predicted to see, with their points."""
    others = np.array([index for index in range(len(town.boxes)) if index != ego])
    distance = np.linalg.norm(town.boxes.centers_m[others, :2] - town.lidar_m[ego, :2], axis=1)
    near = others[distance <= lidar.range_m]
    boxes = town.boxes.take(near)
    points = predict_points(objects=boxes, viewers_m=town.lidar_m[ego : ego + 1], occluders=town.boxes, lidar=lidar)
    points = points.sum(axis=(1, 2))
    seen = np.flatnonzero(points >= 1)
    seen = seen[np.argsort(-points[seen], kind="stable")[:limit]]
    return boxes.take(seen), np.round(points[seen]).astype(np.int64)


class _Clock:
    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.thread_time()
        self.start_wall, self.start_cpu = self.wall, self.cpu

    def lap(self, into: dict) -> None:
        wall, cpu = time.perf_counter(), time.thread_time()
        into["wall"].append((wall - self.wall) * 1e3), into["cpu"].append((cpu - self.cpu) * 1e3)
        self.wall, self.cpu = wall, cpu

    def total(self, into: dict) -> None:
        into["wall"].append((self.wall - self.start_wall) * 1e3), into["cpu"].append((self.cpu - self.start_cpu) * 1e3)


def _percentiles(values: dict) -> dict:
    return {
        f"{clock}_{name}_ms": float(np.percentile(values[clock], q))
        for clock in ("wall", "cpu")
        for name, q in (("p50", 50), ("p99", 99))
    }
