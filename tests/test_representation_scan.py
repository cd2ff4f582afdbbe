"""Decoded clouds moved onto the rays of the LiDAR that saw them (`representation/scan.py`)."""

import numpy as np
import pytest

from adamap.config import LidarConfig, TownConfig
from adamap.representation.dataset import extract_objects, frames_of
from adamap.representation.scan import snap_box_clouds, snap_to_rays
from adamap.world.lidar import ray_pattern
from adamap.world.sources import open_source

TOWN = TownConfig(size_m=240.0, num_vehicles=30, num_parked=3, num_frames=4)
LIDAR = LidarConfig(channels=32, azimuth_steps=1200)


@pytest.fixture(scope="module")
def scan():
    source = open_source("town", seed=3, cavs=3, frames=2, town=TOWN, lidar=LIDAR)
    frames = list(frames_of(source, frame_indices=[1], cav_ids=source.cav_ids))
    return frames, extract_objects(frames, min_points=30)


def test_rays_are_the_lidars_own():
    pattern = ray_pattern(LIDAR)
    np.testing.assert_allclose(snap_to_rays(pattern.directions * 7.5, LIDAR), pattern.directions * 7.5, atol=1e-5)


def test_true_returns_stay_where_they_are(scan):
    frames, _ = scan
    points = np.concatenate([frame.points_in_lidar[:, :3] for frame in frames]).astype(np.float64)
    assert len(points) > 1000
    np.testing.assert_allclose(snap_to_rays(points, LIDAR), points, atol=1e-4)


def test_a_point_moved_less_than_half_a_ray_apart_goes_back(scan):
    _, objects = scan
    assert len(objects) >= 3
    rng = np.random.default_rng(0)
    gap_rad = np.radians(LIDAR.fov_up_deg - LIDAR.fov_down_deg) / (LIDAR.channels - 1)
    step_rad = 2 * np.pi / LIDAR.azimuth_steps
    for i in range(len(objects)):
        raw = objects.raw(i).astype(np.float64)
        half = objects.sizes[i] / 2
        transform = objects.lidar_from_box[i]
        in_lidar = (raw * half) @ transform[:3, :3].T + transform[:3, 3]
        distance = np.linalg.norm(in_lidar, axis=1)
        elevation = np.arcsin(in_lidar[:, 2] / distance) + rng.uniform(-0.4, 0.4, len(raw)) * gap_rad
        azimuth = np.arctan2(in_lidar[:, 1], in_lidar[:, 0]) + rng.uniform(-0.4, 0.4, len(raw)) * step_rad
        moved = distance[:, None] * np.column_stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        moved_box = ((moved - transform[:3, 3]) @ transform[:3, :3]) / half
        assert np.abs(moved_box - raw).max() > 1e-3
        back = snap_box_clouds(moved_box[None], sizes=objects.sizes[i : i + 1], lidar_from_box=objects.lidar_from_box[i : i + 1], lidar=LIDAR)[0]
        np.testing.assert_allclose(back * half, raw * half, atol=2e-4)


def test_snapping_keeps_the_range_and_brings_points_onto_channels():
    rng = np.random.default_rng(1)
    points = rng.uniform(-30, 30, (500, 3)) * [1, 1, 0.1]
    snapped = snap_to_rays(points, LIDAR)
    np.testing.assert_allclose(np.linalg.norm(snapped, axis=1), np.linalg.norm(points, axis=1), rtol=1e-9)
    elevation = np.degrees(np.arcsin(snapped[:, 2] / np.linalg.norm(snapped, axis=1)))
    channels = np.linspace(LIDAR.fov_up_deg, LIDAR.fov_down_deg, LIDAR.channels)
    assert np.abs(elevation[:, None] - channels[None]).min(axis=1).max() < 1e-6


def test_the_boxes_lidar_poses_at_once_are_each_ones():
    from adamap.geometry import invert, world_from_lidar, yaw_rotation
    from adamap.representation.scan import lidar_from_box, lidar_from_boxes

    rng = np.random.default_rng(4)
    sensors = np.stack([world_from_lidar(*rng.uniform(-50, 50, 3), roll=r, pitch=p, yaw=y) for r, p, y in rng.uniform(-0.2, 0.2, (5, 3)) * [1, 1, 15]])
    centers, yaws = rng.uniform(-60, 60, (5, 3)), rng.uniform(-np.pi, np.pi, 5)
    each = []
    for k in range(5):  # world from box, composed by hand, then into the LiDAR frame
        world_from_box = np.eye(4)
        world_from_box[:2, :2], world_from_box[:3, 3] = yaw_rotation(float(yaws[k])), centers[k]
        each.append(invert(sensors[k]) @ world_from_box)
    each = np.stack(each)
    np.testing.assert_allclose(lidar_from_box(sensors[0], center=centers[0], yaw=float(yaws[0])), each[0], atol=1e-12)
    np.testing.assert_allclose(lidar_from_boxes(sensors, centers=centers, yaws=yaws), each, atol=1e-12)
