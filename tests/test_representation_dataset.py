"""Cutting object clouds from scans, the vehicle split and the cache, with a tiny stand-in source."""

from pathlib import Path

import numpy as np
import pytest

from adamap.geometry import invert, transform_points, world_from_lidar
from adamap.representation.dataset import (
    concatenate,
    extract_objects,
    frames_of,
    load_objects,
    split_by_vehicle,
)
from adamap.world.source import GroundTruthBoxes, SensorFrame


class StandInSource:
    """Six boxes on a line; each scan sees a per-vehicle number of surface points (test only)."""

    def __init__(self, *, seed: int = 0):
        rng = np.random.default_rng(seed)
        count = 6
        self._truth = GroundTruthBoxes(
            vehicle_ids=np.arange(10, 10 + count),
            centers=np.column_stack([np.arange(count) * 8.0, np.full(count, 5.0), np.full(count, 0.8)]),
            sizes=np.column_stack([rng.uniform(3.5, 5, count), rng.uniform(1.6, 2, count), rng.uniform(1.3, 1.8, count)]),
            yaws=rng.uniform(-np.pi, np.pi, count),
            velocities=np.zeros((count, 3)),
            type_codes=np.arange(count) % 5,
        )
        self.cav_ids = [10, 11]
        self.num_frames = 3
        self.rate_hz = 10.0

    def truth(self, index):
        return self._truth

    def frame(self, vehicle_id, index):
        rng = np.random.default_rng(100 * vehicle_id + index)
        pose = world_from_lidar(0.0, -3.0 * index, 1.9, roll=0.0, pitch=0.0, yaw=0.3 * index)
        parts, hits = [rng.uniform(-20, 20, (200, 3)) * [1, 1, 0]], [np.full(200, -1)]
        for row, other in enumerate(self._truth.vehicle_ids):
            n = 10 + 25 * row
            local = rng.uniform(-1, 1, (n, 3))
            local[:, 0] = 1.0
            half = self._truth.sizes[row] / 2
            c, s = np.cos(self._truth.yaws[row]), np.sin(self._truth.yaws[row])
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            parts.append((local * half) @ rot.T + self._truth.centers[row])
            hits.append(np.full(n, other))
        world = np.concatenate(parts)
        in_lidar = transform_points(invert(pose), world)
        points = np.column_stack([in_lidar, np.ones(len(world))]).astype(np.float32)
        return SensorFrame(vehicle_id=vehicle_id, frame=index, stamp_ns=index * 100_000_000, points_in_lidar=points,
                           world_from_lidar=pose, ego_velocity=np.zeros(3), truth=self._truth, hit_vehicle=np.concatenate(hits))


def test_extraction_cuts_box_frame_clouds_of_vehicles_with_enough_points():
    source = StandInSource()
    objects = extract_objects(frames_of(source, frame_indices=range(3), cav_ids=source.cav_ids), min_points=30)
    # vehicles with 10 + 25 k points, k = 0..5: k >= 1 has >= 35 points; the scanning CAV itself is skipped
    per_scan = {35, 60, 85, 110, 135}
    # CAV 10 sees vehicles 11..15 (its own 10 points would be too few anyway); CAV 11 skips itself
    assert len(objects) == 3 * 5 + 3 * 4
    assert set(objects.num_points.tolist()) <= per_scan
    assert 10 not in objects.vehicle_keys
    for i in range(len(objects)):
        raw = objects.raw(i)
        np.testing.assert_allclose(raw[:, 0], 1.0, atol=1e-5)
        assert np.abs(raw).max() <= 1 + 1e-5
    row = source.truth(0).index_of(int(objects.vehicle_keys[0]))
    np.testing.assert_allclose(objects.sizes[0], source.truth(0).sizes[row], rtol=1e-6)


def test_split_holds_out_whole_vehicles():
    source = StandInSource()
    objects = extract_objects(frames_of(source, frame_indices=range(3), cav_ids=source.cav_ids))
    train, test = split_by_vehicle(objects, held_out=0.4, seed=0)
    assert len(train) + len(test) == len(objects)
    assert not set(objects.vehicle_keys[train]) & set(objects.vehicle_keys[test])
    assert len(set(objects.vehicle_keys[test])) == 2


def test_a_prior_split_keeps_its_sides_and_only_new_vehicles_are_split():
    source = StandInSource()
    objects = extract_objects(frames_of(source, frame_indices=range(3), cav_ids=source.cav_ids))
    keys = np.unique(objects.vehicle_keys)
    prior = (keys[:2], keys[2:3])  # an earlier run trained on two vehicles and held out one
    train, test = split_by_vehicle(objects, held_out=0.5, seed=0, prior=prior)
    assert set(keys[:2]) <= set(objects.vehicle_keys[train]) and keys[2] in set(objects.vehicle_keys[test])
    assert not set(objects.vehicle_keys[train]) & set(objects.vehicle_keys[test])
    new = set(keys[3:])
    assert len(new & set(objects.vehicle_keys[test])) == round(0.5 * len(new))  # half of the vehicles it never saw
    assert len(train) + len(test) == len(objects)


def test_cache_round_trip_subset_and_concatenate(tmp_path):
    source = StandInSource()
    objects = extract_objects(frames_of(source, frame_indices=range(2), cav_ids=[10]))
    loaded = load_objects(objects.save(tmp_path / "objects.npz"))
    np.testing.assert_array_equal(loaded.points, objects.points)
    np.testing.assert_array_equal(loaded.offsets, objects.offsets)
    sub = loaded.subset(np.array([2, 0]))
    np.testing.assert_array_equal(sub.raw(0), objects.raw(2))
    both = concatenate([objects, sub])
    assert len(both) == len(objects) + 2
    np.testing.assert_array_equal(both.raw(len(objects) + 1), objects.raw(0))
    clouds = both.resampled(64, rng=np.random.default_rng(0))
    assert clouds.shape == (len(both), 64, 3) and clouds.dtype == np.float32


def test_a_cache_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    objects = extract_objects(frames_of(StandInSource(), frame_indices=range(2), cav_ids=[10]))
    path = objects.save(tmp_path / "objects.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["objects.npz"]

    def cut_off(file, **arrays):  # a write that dies halfway (killed, disk full) after some bytes
        Path(file).write_bytes(b"PK\x03\x04 half")
        raise OSError("no space left on device")

    monkeypatch.setattr(np, "savez_compressed", cut_off)
    with pytest.raises(OSError, match="no space"):
        objects.save(tmp_path / "other.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["objects.npz"]  # neither part of a file nor a leftover
    with pytest.raises(OSError):
        objects.save(path)
    np.testing.assert_array_equal(load_objects(path).points, objects.points)  # the old one is kept


def test_each_object_keeps_where_its_scans_lidar_stood(tmp_path):
    source = StandInSource()
    objects = extract_objects(frames_of(source, frame_indices=[2], cav_ids=[11]))
    frame = source.frame(11, 2)
    for i in range(len(objects)):
        metric = objects.raw(i) * objects.sizes[i] / 2
        in_lidar = transform_points(objects.lidar_from_box[i], metric)
        hit = frame.points_in_lidar[frame.hit_vehicle == objects.vehicle_keys[i], :3]
        np.testing.assert_allclose(in_lidar, hit, atol=1e-4)
    loaded = load_objects(objects.save(tmp_path / "objects.npz"))
    np.testing.assert_array_equal(loaded.lidar_from_box, objects.lidar_from_box)
    np.testing.assert_array_equal(loaded.subset(np.array([1])).lidar_from_box[0], objects.lidar_from_box[1])


def test_samples_written_before_the_lidar_poses_load_without_them(tmp_path):
    source = StandInSource()
    objects = extract_objects(frames_of(source, frame_indices=[0], cav_ids=[10]))
    objects.lidar_from_box = None
    loaded = load_objects(objects.save(tmp_path / "old.npz"))
    assert loaded.lidar_from_box is None and loaded.subset(np.array([0])).lidar_from_box is None
    np.testing.assert_array_equal(loaded.points, objects.points)
