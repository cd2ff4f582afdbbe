"""The detector's cheaper paths give the values of the plain computations they replace, bit
for bit: the pruned L-shape search, the sums and ranges, the clusters and their means, the
host test, the world points and the town mask on the raster."""

import numpy as np
import pytest
from scipy import ndimage

from adamap.perception import boxfit
from adamap.perception.boxfit import axis_ranges, coarse_closeness, lshape_yaw
from adamap.perception.clustering import cluster_bev, cluster_order
from adamap.perception.detection import (
    JOIN_GAP_M,
    LARGEST_M,
    Detection,
    _Accepted,
    _AcceptedBoxes,
    _host,
    _inside_footprints,
    _segment_means,
    _world_points,
)
from tests.test_perception_boxfit import visible_faces
from tests.test_perception_fast_paths import _reference_mask, _town_background


def _reference_closeness(xy, angles, floor_m):
    """The closeness of every angle as the detector first scored it: all angles, (n, A)."""
    cos, sin = np.cos(angles), np.sin(angles)
    along = xy[:, :1] * cos + xy[:, 1:2] * sin
    across = -xy[:, :1] * sin + xy[:, 1:2] * cos
    d_along = np.minimum(along - along.min(axis=0), along.max(axis=0) - along)
    d_across = np.minimum(across - across.min(axis=0), across.max(axis=0) - across)
    return (1.0 / np.maximum(np.minimum(d_along, d_across), floor_m)).sum(axis=0)


def _reference_lshape_yaw(xy, *, steps=90, floor_m=0.02):
    coarse = np.arange(steps) * (np.pi / 2 / steps)
    best = coarse[int(np.argmax(_reference_closeness(xy, coarse, floor_m)))]
    fine = best + np.linspace(-0.5, 0.5, 11) * (np.pi / 2 / steps)
    return float(np.mod(fine[int(np.argmax(_reference_closeness(xy, fine, floor_m)))], np.pi / 2))


def _point_sets():
    """L-shapes of every size and heading with LiDAR-like noise, far and near, and the hard
    cases: a regular grid of faces, a line, repeated points, a handful of points."""
    rng = np.random.default_rng(11)
    sets = []
    for _ in range(120):
        length, width = rng.uniform(1.5, 12.0), rng.uniform(1.2, 2.6)
        yaw, center = rng.uniform(-np.pi, np.pi), rng.uniform(-60, 60, 2)
        faces = visible_faces(center, length, width, 1.5, yaw, spacing=rng.uniform(0.05, 0.4))[:, :2]
        faces = faces[rng.permutation(len(faces))[: int(rng.integers(5, 600))]]
        sets.append(faces + rng.normal(scale=rng.choice([0.0, 0.01, 0.05]), size=faces.shape))
    sets.append(visible_faces([12.0, 5.0], 4.6, 1.8, 1.5, 0.3)[:, :2])
    sets.append(np.column_stack([np.linspace(3, 9, 80), np.linspace(-2, 1, 80)]))
    sets.append(np.repeat(rng.normal(size=(10, 2)) + [20, 3], 8, axis=0))
    sets.append(rng.normal(size=(7, 2)) + [5, 5])
    return sets


def test_the_pruned_search_finds_the_best_angle_of_the_full_search():
    angles = np.arange(90) * (np.pi / 2 / 90)
    for xy in _point_sets():
        full = _reference_closeness(xy, angles, 0.02)
        pruned = coarse_closeness(xy)
        scored = np.isfinite(pruned)
        assert np.array_equal(pruned[scored], full[scored])  # the same sums, bit for bit
        assert int(np.argmax(pruned)) == int(np.argmax(full))
        assert lshape_yaw(xy) == _reference_lshape_yaw(xy)
    for xy in _point_sets()[:10]:  # other grids: ones sampled to their last angle, and a coarse one
        for steps in (7, 31, 45):
            assert lshape_yaw(xy, steps=steps) == _reference_lshape_yaw(xy, steps=steps)


def test_the_pruned_search_scores_few_angles_on_a_vehicle():
    rng = np.random.default_rng(2)
    xy = visible_faces([14.0, -6.0], 4.6, 1.8, 1.5, 0.7)[:, :2]
    xy = xy[rng.permutation(len(xy))[:300]] + rng.normal(scale=0.02, size=(300, 2))
    assert np.isfinite(coarse_closeness(xy)).sum() <= 40  # of 90


def test_points_that_are_not_finite_score_every_angle_as_before():
    xy = _point_sets()[0].copy()
    xy[3] = np.nan
    angles = np.arange(90) * (np.pi / 2 / 90)
    assert np.array_equal(coarse_closeness(xy), _reference_closeness(xy, angles, 0.02), equal_nan=True)
    assert lshape_yaw(xy) == _reference_lshape_yaw(xy)


def test_one_column_is_summed_point_after_point():
    rng = np.random.default_rng(4)
    distance = rng.uniform(0.0, 0.5, (1, 1000))
    expected = (1.0 / np.maximum(distance.T, 0.02)).sum(axis=0)  # two columns wide: row after row
    two = np.vstack([distance, distance])
    assert np.array_equal(boxfit._sum_inverse(distance, 0.02), expected)
    assert np.array_equal(boxfit._sum_inverse(two, 0.02)[:1], expected)


def test_axis_ranges_are_the_column_minima_and_maxima():
    rng = np.random.default_rng(5)
    projected = rng.normal(size=(5000, 2)) * 4
    lo, hi = axis_ranges(projected)
    assert np.array_equal(lo, projected.min(axis=0)) and np.array_equal(hi, projected.max(axis=0))


def _reference_cluster_bev(xy, *, cell_m):
    """Clusters as the detector first found them (grid of (n, 2) cells, 8-connected labels)."""
    origin = xy.min(axis=0) - cell_m
    cells = np.floor((xy - origin) / cell_m).astype(np.int64)
    occupied = np.zeros((int(cells[:, 0].max()) + 2, int(cells[:, 1].max()) + 2), dtype=bool)
    occupied[cells[:, 0], cells[:, 1]] = True
    labels, count = ndimage.label(occupied, structure=np.ones((3, 3), dtype=bool))
    point_labels = labels[cells[:, 0], cells[:, 1]]
    order = np.argsort(point_labels, kind="stable")
    bounds = np.searchsorted(point_labels[order], np.arange(1, count + 2))
    return [order[bounds[i] : bounds[i + 1]] for i in range(count)]


@pytest.mark.parametrize("clusters", [12, 400])  # 8-bit and 16-bit labels
def test_cluster_order_lists_the_clusters_of_the_plain_grid(clusters):
    rng = np.random.default_rng(clusters)
    centers = rng.uniform(-150, 150, (clusters, 2))
    xy = (centers[rng.integers(0, clusters, 30_000)] + rng.normal(scale=0.8, size=(30_000, 2))).astype(np.float32)
    expected = _reference_cluster_bev(xy, cell_m=0.3)
    order, bounds = cluster_order(xy, cell_m=0.3)
    assert len(bounds) - 1 == len(expected)
    assert all(np.array_equal(order[bounds[k] : bounds[k + 1]], c) for k, c in enumerate(expected))
    assert all(np.array_equal(a, b) for a, b in zip(cluster_bev(xy, cell_m=0.3, min_points=1), expected))
    means = np.column_stack([_segment_means(np.ascontiguousarray(xy[order, axis]), bounds) for axis in range(2)])
    assert np.array_equal(means, np.array([xy[c].mean(axis=0) for c in expected]))


def _reference_host(centroid, xy, accepted, *, margin_m=0.3):
    detections = [a.detection for a in accepted]
    centers = np.array([d.center_m[:2] for d in detections])
    half = np.array([d.size_m[:2] for d in detections]) / 2 + margin_m
    yaws = np.array([d.yaw_rad for d in detections])
    inside = _inside_footprints(centroid[None, :], centers, half, yaws)[0]
    if inside.any():
        return int(np.flatnonzero(inside)[0])
    for k in np.flatnonzero(np.linalg.norm(centers - centroid, axis=1) <= LARGEST_M[0] / 2 + JOIN_GAP_M):
        if accepted[k].takes(xy):
            return int(k)
    return None


def test_the_host_test_in_python_floats_picks_the_boxes_numpy_picks():
    rng = np.random.default_rng(6)
    found = set()
    for _ in range(60):
        accepted = _AcceptedBoxes()
        for _ in range(int(rng.integers(1, 8))):
            center, yaw = np.append(rng.uniform(-20, 20, 2), -1.5), float(rng.uniform(-np.pi, np.pi))
            size = np.array([rng.uniform(3.5, 12.0), rng.uniform(1.6, 2.6), 1.6])
            detection = Detection(center, size, yaw, "sedan", 0.9, np.arange(3), None)
            accepted.append(_Accepted.of(detection, None, [0], (center[:2] + rng.normal(size=(50, 2))).astype(np.float32)))
        for _ in range(20):
            xy = (rng.uniform(-20, 20, 2) + rng.normal(scale=0.5, size=(30, 2))).astype(np.float32)
            centroid = xy.mean(axis=0)
            host = _host(centroid, xy, accepted)
            assert host == _reference_host(centroid, xy, accepted.items)
            found.add(host is None)
    assert found == {True, False}


def test_world_points_are_the_broadcast_transform_laid_out_by_coordinate():
    rng = np.random.default_rng(8)
    cloud = np.column_stack([rng.normal(scale=40, size=(50_000, 2)), rng.normal(scale=2, size=(50_000, 2))]).astype(np.float32)
    for angles in ([0.0, 0.0, np.pi / 2], [0.02, -0.03, 1.1], rng.normal(size=3)):
        a, b, c = angles
        rotation = (
            np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
            @ np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
            @ np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        )
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rotation, rng.uniform(-300, 300, 3)
        transform = transform.astype(np.float32)
        points = cloud[:, :3]
        world = _world_points(points, transform)
        assert world.flags.f_contiguous
        # BLAS rounds R @ points.T as points @ R.T here (bit for bit); allow one float32 ulp elsewhere
        np.testing.assert_array_max_ulp(world, points @ transform[:3, :3].T + transform[:3, 3], maxulp=1)


def test_town_mask_on_the_raster_matches_the_reference_in_every_layout():
    rng = np.random.default_rng(9)
    points = np.column_stack([rng.uniform(-8.5, 7.5, 5000), rng.uniform(-3.8, 3.2, 5000), rng.uniform(-1, 13, 5000)])
    for amplitudes in ((0.0, 0.0), (0.8, 0.5)):
        background = _town_background(amplitudes)
        expected = _reference_mask(background, points)
        assert 0 < expected.sum() < len(points)
        for cloud in (points, points.astype(np.float32)):
            expected = _reference_mask(background, np.asarray(cloud, dtype=np.float64))
            assert np.array_equal(background.mask(cloud), expected)
            assert np.array_equal(background.mask(np.asfortranarray(cloud)), expected)  # as the detector passes it
