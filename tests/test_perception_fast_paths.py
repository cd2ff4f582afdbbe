"""The fast paths of perception agree with plain reference versions: the town's background
mask, point extraction from predicted boxes, and the track-prior detector."""

from dataclasses import dataclass

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from adamap.perception.boxfit import fit_box
from adamap.perception.detection import ClusterDetector, TrackPriors, nearest_axis
from adamap.perception.extraction import points_in_boxes
from adamap.world.layout import Ground
from adamap.world.scenery import StaticBoxes, TownBackground
from adamap.world.source import SensorFrame
from tests.test_perception_boxfit import visible_faces


@dataclass
class _Layout:
    ground: Ground


def _reference_mask(background: TownBackground, points: np.ndarray) -> np.ndarray:
    """The mask point by point: on the ground, or within a raster cell's static height span."""
    on = np.abs(points[:, 2] - background.ground_height(points[:, :2])) <= background.tolerance_m
    cells = np.floor((points[:, :2] - background._origin) / background.raster_m).astype(np.int64)
    for k, (cx, cy) in enumerate(cells):
        if on[k] or not (0 <= cx < background._top.shape[0] and 0 <= cy < background._top.shape[1]):
            continue
        on[k] = background._bottom[cx, cy] <= points[k, 2] <= background._top[cx, cy]
    return on


def _town_background(amplitudes) -> TownBackground:
    boxes = StaticBoxes(
        np.array([[0.0, 0.0, -0.3], [6.0, -4.0, 2.0], [-9.0, 3.0, -0.3]]),
        np.array([[5.0, 3.0, 12.0], [8.0, -1.0, 5.0], [-8.7, 3.3, 6.0]]),
        np.array([0, 4, 2]),
    )
    ground = Ground(amplitudes_m=amplitudes, wavelengths_m=(60.0, 45.0), phases=(0.3, 1.1))
    return TownBackground(_Layout(ground), boxes)


def test_town_mask_matches_the_reference_on_flat_and_hilly_ground():
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(-15, 15, 4000), rng.uniform(-10, 10, 4000), rng.uniform(-1, 13, 4000)])
    for amplitudes in ((0.0, 0.0), (0.8, 0.5)):
        background = _town_background(amplitudes)
        ground = points.copy()
        ground[:500, 2] = background.ground_height(ground[:500, :2]) + rng.uniform(-0.2, 0.2, 500)
        for cloud in (ground, ground.astype(np.float32)):
            expected = _reference_mask(background, np.asarray(cloud, dtype=np.float64))
            assert np.array_equal(background.mask(cloud), expected)
        assert background.mask(ground)[:500].all()


def _reference_extraction(points, centers, sizes, yaws, *, margin_m, clearance_m=0.25):
    result = []
    for c, s, y in zip(centers, sizes, yaws):
        offset = points[:, :2].astype(np.float64) - c[:2]
        along = offset[:, 0] * np.cos(y) + offset[:, 1] * np.sin(y)
        across = -offset[:, 0] * np.sin(y) + offset[:, 1] * np.cos(y)
        inside = (np.abs(along) <= s[0] / 2 + margin_m) & (np.abs(across) <= s[1] / 2 + margin_m)
        inside &= (points[:, 2] >= c[2] - s[2] / 2 + clearance_m) & (points[:, 2] <= c[2] + s[2] / 2 + margin_m)
        result.append(np.flatnonzero(inside))
    return result


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), boxes=st.integers(1, 12))
def test_extraction_equals_a_full_test_of_every_point(seed, boxes):
    rng = np.random.default_rng(seed)
    points = np.column_stack(
        [rng.uniform(-30, 30, 20_000), rng.uniform(-30, 30, 20_000), rng.uniform(-2.5, 2.0, 20_000)]
    ).astype(np.float32)
    centers = np.column_stack([rng.uniform(-25, 25, boxes), rng.uniform(-25, 25, boxes), rng.uniform(-2.0, -1.0, boxes)])
    centers[boxes // 2 :, :2] = centers[: boxes - boxes // 2, :2] + rng.uniform(-2, 2, (boxes - boxes // 2, 2))
    sizes = np.column_stack([rng.uniform(3, 11, boxes), rng.uniform(1.6, 2.6, boxes), rng.uniform(1.4, 3.2, boxes)])
    yaws = rng.uniform(-np.pi, np.pi, boxes)
    found = points_in_boxes(points, centers, sizes, yaws, margin_m=0.3)
    expected = _reference_extraction(points, centers, sizes, yaws, margin_m=0.3)
    for got, want in zip(found, expected):
        assert np.array_equal(np.sort(got), want)


def test_nearest_axis_resolves_length_and_width_swaps():
    assert np.isclose(nearest_axis(0.1, 1.6), 0.1 + np.pi / 2)
    assert np.isclose(nearest_axis(0.1, -3.0), 0.1 - np.pi)
    assert abs(nearest_axis(1.2, 1.25) - 1.2) < 1e-9


def test_fit_with_a_track_heading_and_size_grows_to_the_tracks_size():
    center = np.array([20.0, 0.0])
    rear = visible_faces(center, 6.8, 2.3, 2.6, 0.0)  # a long truck, only its rear face seen
    box = fit_box(rear, ground_z=0.0, yaw_rad=0.0, size_m=np.array([6.8, 2.3, 2.6]))
    assert np.linalg.norm(box.center_m[:2] - center) < 0.1
    assert abs(box.yaw_rad) < 1e-9


def scan_frame(points: np.ndarray) -> SensorFrame:
    """A scan of `points` (N, 3) with the LiDAR at the world origin."""
    cloud = np.column_stack([points, np.zeros(len(points))]).astype(np.float32)
    return SensorFrame(0, 0, 0, cloud, np.eye(4), np.zeros(3), None)


class FlatGround:
    """Flat ground at z = 0 (the LiDAR frame is the world frame here)."""

    def mask(self, points):
        return np.abs(np.asarray(points)[:, 2]) <= 0.25

    def ground_height(self, xy):
        return np.zeros(len(xy))


def test_track_priors_join_the_fragments_of_one_vehicle():
    # A bus seen from its side with a 1.2 m gap (a pole's shadow): two clusters without a prior.
    center, yaw = np.array([4.0, 9.0]), 0.0
    points = visible_faces(center, 11.0, 2.5, 3.1, yaw, spacing=0.15)
    points = points[np.abs(points[:, 0] - 2.0) > 0.6]
    detector = ClusterDetector()
    assert len(detector.detect(scan_frame(points), background=FlatGround())) == 2
    priors = TrackPriors(
        np.array([[*center, 1.55]]), np.array([[11.0, 2.5, 3.1]]), np.array([yaw]), ["bus"], np.array([True])
    )
    joined = detector.detect(scan_frame(points), background=FlatGround(), priors=priors)
    assert len(joined) == 1
    assert len(joined[0].point_indices) == len(points)
    assert np.linalg.norm(joined[0].center_m[:2] - center) < 0.15
    assert abs(joined[0].yaw_rad - yaw) < np.radians(1.0) and joined[0].label == "bus"
