"""OPV2V: export the synthetic town, read it back, get the same frames and boxes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adamap.config import LidarConfig, TownConfig
from adamap.geometry import world_from_lidar
from adamap.world.opv2v import (
    Opv2vSource,
    export_opv2v,
    points_in_boxes,
    pose_to_transform,
    read_yaml,
    transform_to_pose,
)
from adamap.world.sources import open_source
from adamap.world.town import TownSource


@pytest.fixture(scope="module")
def town():
    return TownSource(
        TownConfig(seed=1, size_m=240.0, num_vehicles=30, num_parked=4, num_frames=6),
        LidarConfig(channels=16, azimuth_steps=500, range_noise_m=0.02, dropout=0.05),
        cavs=4,
    )


@pytest.fixture(scope="module")
def exported(town, tmp_path_factory):
    return export_opv2v(town, tmp_path_factory.mktemp("opv2v") / "scenario", frames=3, cavs=[0, 2])


def test_export_writes_the_opv2v_layout(exported):
    assert sorted(p.name for p in exported.iterdir() if p.is_dir()) == ["0", "2"]
    names = sorted(p.name for p in (exported / "0").iterdir())
    assert "000000.pcd" in names and "000002.yaml" in names
    header = (exported / "0" / "000001.pcd").read_text().splitlines()[:11]
    assert "FIELDS x y z rgb" in header and "DATA ascii" in header
    meta = read_yaml(exported / "2" / "000000.yaml")
    assert len(meta["lidar_pose"]) == 6 and len(meta["true_ego_pos"]) == 6
    entry = next(iter(meta["vehicles"].values()))
    assert {"location", "center", "extent", "angle", "speed"} <= set(entry)
    assert 2 not in meta["vehicles"], "a CAV does not list itself among the vehicles"


def test_round_trip_gives_back_the_same_frames_and_boxes(town, exported):
    read = open_source(f"opv2v:{exported}")
    assert read.cav_ids == [0, 2] and read.num_frames == 3 and read.rate_hz == 10.0
    for vehicle_id in read.cav_ids:
        for index in range(3):
            a, b = town.frame(vehicle_id, index), read.frame(vehicle_id, index)
            assert np.allclose(a.points_in_lidar[:, :3], b.points_in_lidar[:, :3], atol=1e-5)
            assert np.allclose(a.points_in_lidar[:, 3], b.points_in_lidar[:, 3], atol=1 / 255 + 1e-6)
            assert np.allclose(a.world_from_lidar, b.world_from_lidar, atol=1e-9)
            assert np.array_equal(a.hit_vehicle, b.hit_vehicle)
            assert np.allclose(a.ego_velocity, b.ego_velocity, atol=1e-6)
            assert b.stamp_ns == a.stamp_ns
            ta, tb = a.truth, b.truth
            assert np.array_equal(ta.vehicle_ids, tb.vehicle_ids)
            assert np.allclose(ta.centers, tb.centers) and np.allclose(ta.sizes, tb.sizes)
            assert np.allclose(np.angle(np.exp(1j * (ta.yaws - tb.yaws))), 0, atol=1e-9)
            assert np.array_equal(ta.type_codes, tb.type_codes)
            assert np.allclose(ta.velocities, tb.velocities, atol=1e-6)


def test_labels_from_boxes_without_the_hits_file(town, exported):
    read = Opv2vSource(exported)
    frame = read.frame(0, 1)
    labels = points_in_boxes(frame.points_in_lidar[:, :3], frame.truth, frame.world_from_lidar, skip=0)
    assert np.mean(labels == frame.hit_vehicle) > 0.995
    (exported / "0" / "000001_hits.npy").rename(exported / "0" / "hits.bak")
    try:
        fallback = Opv2vSource(exported).frame(0, 1)
    finally:
        (exported / "0" / "hits.bak").rename(exported / "0" / "000001_hits.npy")
    assert np.array_equal(fallback.hit_vehicle, labels)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-300, 300), st.floats(-300, 300), st.floats(-5, 20),
    st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.1, 3.1),
)
def test_pose_conversion_round_trips(x, y, z, roll, pitch, yaw):
    transform = world_from_lidar(x, y, z, roll=roll, pitch=pitch, yaw=yaw)
    pose = transform_to_pose(transform)
    assert pose[1] == pytest.approx(-y)
    assert np.allclose(pose_to_transform(pose), transform, atol=1e-9)


def test_carla_pose_is_mirrored(tmp_path):
    # a vehicle at CARLA (10, 5) heading CARLA yaw +90 deg (towards +y there, to the right) faces -y here
    transform = pose_to_transform([10.0, 5.0, 1.0, 0.0, 90.0, 0.0])
    assert np.allclose(transform[:3, 3], [10.0, -5.0, 1.0])
    assert np.allclose(transform[:3, 0], [0.0, -1.0, 0.0], atol=1e-12)


def test_yaml_reads_exponent_floats_without_a_dot(tmp_path):
    path = tmp_path / "000000.yaml"
    path.write_text("ego_speed: 1e-05\nlidar_pose: [1, 2.5, 3e2, 0, 0, 0]\n")
    meta = read_yaml(path)
    assert isinstance(meta["ego_speed"], float) and meta["ego_speed"] == 1e-05
    assert meta["lidar_pose"][2] == 300.0


def test_reader_refuses_what_is_not_opv2v(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        Opv2vSource(tmp_path / "missing")
    with pytest.raises(ValueError, match="no OPV2V scenario"):
        Opv2vSource(tmp_path)
