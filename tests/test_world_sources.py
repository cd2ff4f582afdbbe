"""One way to name a source, and the town's HD map."""

from __future__ import annotations

import numpy as np
import pytest

from adamap.config import LidarConfig, TownConfig
from adamap.geometry import transform_points
from adamap.world.source import background_of
from adamap.world.sources import open_source
from adamap.world.town import TownSource
from adamap.world.tools import bench_lidar, render_preview, scenario_info

TOWN = TownConfig(size_m=240.0, num_vehicles=30, num_parked=3, num_frames=20)
LIDAR = LidarConfig(channels=16, azimuth_steps=600)


@pytest.fixture(scope="module")
def town():
    return open_source("town", seed=3, cavs=5, frames=10, town=TOWN, lidar=LIDAR)


def test_open_source_town(town):
    assert isinstance(town, TownSource)
    assert town.town.seed == 3 and town.cav_ids == [0, 1, 2, 3, 4] and town.num_frames == 10
    default = open_source("town", town=TOWN, lidar=LIDAR)
    assert default.cav_ids == list(range(30)), "every driving vehicle is a CAV by default"
    chosen = open_source("town", cavs=[4, 9], town=TOWN, lidar=LIDAR)
    assert chosen.cav_ids == [4, 9]


@pytest.mark.parametrize("spec", ["carla", "opv2v:", "", "Town"])
def test_bad_specs_say_what_to_write(spec):
    with pytest.raises(ValueError) as error:
        open_source(spec)
    assert "'town'" in str(error.value) and "opv2v:PATH" in str(error.value)


def test_bad_cavs_are_refused():
    with pytest.raises(ValueError, match="driving vehicles"):
        open_source("town", cavs=31, town=TOWN, lidar=LIDAR)


def test_background_marks_ground_and_scenery_not_vehicles(town):
    background = background_of(town)
    assert background is not None
    frame = town.frame(1, 4)
    world = transform_points(frame.world_from_lidar, frame.points_in_lidar[:, :3])
    static = background.mask(world)
    on_vehicle = frame.hit_vehicle >= 0
    assert static[~on_vehicle].mean() > 0.99
    assert on_vehicle.any() and static[on_vehicle].mean() < 0.1
    assert np.allclose(background.ground_height(np.zeros((3, 2))), 0.0)


def test_scenario_info_and_bench(town):
    info = scenario_info(town, sample_scans=2)
    assert info["num_cavs"] == 5 and info["num_frames"] == 10 and info["num_vehicles"] == 33
    assert sum(info["vehicle_types"].values()) == 33
    assert info["points_per_scan_median"] > 1000
    result = bench_lidar(town, scans=3, reference=False)
    assert result["rays_per_scan"] == 16 * 600 and result["scans"] == 3
    for key in ("ms_per_scan_median", "ms_per_scan_p90", "points_per_scan_median", "points_per_object_median",
                "objects_in_range_median", "points_per_object_mean", "points_per_object_std"):
        assert result[key] >= 0
    assert result["ms_per_scan_p90"] >= result["ms_per_scan_median"] > 0


def test_render_preview_writes_a_png(town, tmp_path):
    path = render_preview(town, vehicle_id=2, frame=3, out_path=tmp_path / "town.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
