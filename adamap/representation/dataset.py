"""Object clouds cut from LiDAR scans, for training and evaluating the VAE.

Every vehicle that a CAV's scan hit with at least `min_points` points becomes one sample: its
points in the box frame of its ground-truth box (see `frames.py`), with the box size, the vehicle
type, the viewing distance, the raw point count and where the scan's LiDAR stood (`scan.py`).
Samples are split by vehicle (never by view), so that the held-out split holds vehicles the
model never saw.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from adamap.geometry import transform_points
from adamap.representation.frames import resample, to_box_frame
from adamap.representation.scan import lidar_from_box


@dataclass
class ObjectClouds:
    """Variable-size object clouds, concatenated.

    `points` (P, 3) float32 box-frame points of every object in a row; object i owns
    points[offsets[i]:offsets[i + 1]]. Per object (K,): `sizes` (K, 3) full box sizes in metres,
    `vehicle_keys` int64 (unique per vehicle across towns), `type_codes` int64, `distance_m`
    float32 from the sensor to the box centre, `num_points` int64 raw point count and
    `lidar_from_box` (K, 4, 4) float64, the true-scale box frame in the LiDAR frame of the scan
    (`scan.lidar_from_box`); None in samples written before it was kept.
    """

    points: np.ndarray
    offsets: np.ndarray
    sizes: np.ndarray
    vehicle_keys: np.ndarray
    type_codes: np.ndarray
    distance_m: np.ndarray
    lidar_from_box: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.sizes)

    @property
    def num_points(self) -> np.ndarray:
        return np.diff(self.offsets)

    def raw(self, index: int) -> np.ndarray:
        """Box-frame points (n_i, 3) of object `index`."""
        return self.points[self.offsets[index] : self.offsets[index + 1]]

    def subset(self, indices: np.ndarray) -> "ObjectClouds":
        """The objects at `indices`, in that order."""
        indices = np.asarray(indices, dtype=np.int64)
        parts = [self.raw(i) for i in indices]
        lengths = np.array([len(p) for p in parts], dtype=np.int64)
        return ObjectClouds(
            points=np.concatenate(parts) if parts else np.zeros((0, 3), np.float32),
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            sizes=self.sizes[indices],
            vehicle_keys=self.vehicle_keys[indices],
            type_codes=self.type_codes[indices],
            distance_m=self.distance_m[indices],
            lidar_from_box=None if self.lidar_from_box is None else self.lidar_from_box[indices],
        )

    def resampled(self, n: int, *, rng: np.random.Generator, indices: np.ndarray | None = None) -> np.ndarray:
        """Clouds (K, n, 3) float32, each object's raw points resampled to n."""
        indices = np.arange(len(self)) if indices is None else indices
        return np.stack([resample(self.raw(i), n, rng=rng) for i in indices]).astype(np.float32)

    def save(self, path: str | Path) -> Path:
        """Write the objects to `path` (.npz) whole or not at all: another process that opens it
        while it is being written (a dataset cache takes seconds) finds no file rather than part of one."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".{path.stem}.{os.getpid()}.partial.npz")
        try:
            np.savez_compressed(partial, **{name: value for name, value in self.__dict__.items() if value is not None})
            os.replace(partial, path)
        finally:
            partial.unlink(missing_ok=True)
        return path


def load_objects(path: str | Path) -> ObjectClouds:
    with np.load(path) as data:
        return ObjectClouds(**{name: data[name] for name in ObjectClouds.__dataclass_fields__ if name in data.files})


def objects_of_frame(frame, *, min_points: int, key_base: int = 0) -> list[tuple]:
    """(box-frame points, size, vehicle key, type code, distance, lidar_from_box) per vehicle hit
    >= min_points."""
    hit = frame.hit_vehicle
    if len(hit) == 0:
        return []
    ids, counts = np.unique(hit[hit >= 0], return_counts=True)
    world = transform_points(frame.world_from_lidar, frame.points_in_lidar[:, :3])
    sensor = frame.world_from_lidar[:3, 3]
    found = []
    for vehicle_id in ids[counts >= min_points]:
        if vehicle_id == frame.vehicle_id:
            continue
        row = frame.truth.index_of(int(vehicle_id))
        center, size, yaw = frame.truth.centers[row], frame.truth.sizes[row], float(frame.truth.yaws[row])
        box_points = to_box_frame(world[hit == vehicle_id], center=center, size=size, yaw=yaw)
        distance = float(np.linalg.norm(center - sensor))
        found.append((box_points, size, key_base + int(vehicle_id), int(frame.truth.type_codes[row]), distance,
                      lidar_from_box(frame.world_from_lidar, center=center, yaw=yaw)))
    return found


def extract_objects(frames: Iterable, *, min_points: int = 30, key_base: int = 0) -> ObjectClouds:
    """Object clouds of every frame in `frames` (SensorFrame objects)."""
    found = [item for frame in frames for item in objects_of_frame(frame, min_points=min_points, key_base=key_base)]
    return _pack(found)


def _pack(found: list[tuple]) -> ObjectClouds:
    lengths = np.array([len(item[0]) for item in found], dtype=np.int64)
    return ObjectClouds(
        points=np.concatenate([item[0] for item in found]).astype(np.float32) if found else np.zeros((0, 3), np.float32),
        offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        sizes=np.array([item[1] for item in found], dtype=np.float32).reshape(-1, 3),
        vehicle_keys=np.array([item[2] for item in found], dtype=np.int64),
        type_codes=np.array([item[3] for item in found], dtype=np.int64),
        distance_m=np.array([item[4] for item in found], dtype=np.float32),
        lidar_from_box=(np.array([item[5] for item in found], dtype=np.float64).reshape(-1, 4, 4)
                        if all(len(item) > 5 and item[5] is not None for item in found) else None),
    )


def concatenate(parts: list[ObjectClouds]) -> ObjectClouds:
    """All objects of `parts`, one after the other (their LiDAR poses if every part has them)."""
    found = [
        (part.raw(i), part.sizes[i], part.vehicle_keys[i], part.type_codes[i], part.distance_m[i],
         part.lidar_from_box[i] if part.lidar_from_box is not None else None)
        for part in parts
        for i in range(len(part))
    ]
    return _pack(found)


def frames_of(source, *, frame_indices: Iterable[int], cav_ids: Iterable[int]):
    """Every (cav, frame) scan of a SensorSource, CAV-major."""
    frame_indices = list(frame_indices)
    for cav in cav_ids:
        for index in frame_indices:
            yield source.frame(cav, index)


def split_by_vehicle(objects: ObjectClouds, *, held_out: float, seed: int,
                     prior: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the training and held-out objects; no vehicle is in both.

    `prior` (training keys, held-out keys) of an earlier split, such as that of weights a run
    starts from: its vehicles keep their side, and only the others are split, `held_out` of them
    held out. Without it every vehicle is split."""
    keys = np.unique(objects.vehicle_keys)
    if prior is not None:
        keys = np.setdiff1d(keys, np.concatenate([np.asarray(part, np.int64) for part in prior]))
    rng = np.random.default_rng(seed)
    count = max(1, int(round(held_out * len(keys)))) if len(keys) > 1 else 0
    test_keys = rng.choice(keys, size=count, replace=False)
    if prior is not None:
        test_keys = np.concatenate([test_keys, np.asarray(prior[1], np.int64)])
    is_test = np.isin(objects.vehicle_keys, test_keys)
    return np.flatnonzero(~is_test), np.flatnonzero(is_test)


TOWN_KEY = 1_000_000
"""A vehicle's key is TOWN_KEY x its town's seed + its id in that town."""


@dataclass(frozen=True)
class TownDatasetSpec:
    """Which town scans make the dataset: one town per seed, some CAVs, every `frame_step` frame."""

    seeds: tuple[int, ...] = (0, 1)
    cavs: int = 40
    frames: int = 60
    frame_step: int = 5
    min_points: int = 30

    def key(self) -> str:
        text = json.dumps(self.__dict__, sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:10]


def town_objects(spec: TownDatasetSpec, *, cache_dir: str | Path = "runs/cache", log=print) -> ObjectClouds:
    """The objects of `spec`'s town scans, built once and cached as an .npz under `cache_dir`."""
    from adamap.world.sources import open_source

    path = Path(cache_dir) / f"vae_objects_{spec.key()}.npz"
    if path.exists():
        cached = load_objects(path)
        if cached.lidar_from_box is not None:
            return cached
        log(f"{path} was written before the scans' LiDAR poses were kept: building it again")
    parts = []
    for seed in spec.seeds:
        source = open_source("town", seed=seed, cavs=spec.cavs, frames=spec.frames)
        frames = frames_of(source, frame_indices=range(0, spec.frames, spec.frame_step), cav_ids=source.cav_ids)
        parts.append(extract_objects(frames, min_points=spec.min_points, key_base=seed * TOWN_KEY))
        log(f"town seed {seed}: {len(parts[-1])} objects")
    objects = concatenate(parts)
    objects.save(path)
    log(f"cached {len(objects)} objects to {path}")
    return objects
