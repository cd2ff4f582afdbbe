"""Graph-based selection and the visibility model behind it."""

import numpy as np
import pytest

from adamap.config import ControlConfig, LidarConfig
from adamap.control import ObjectBoxes, predict_points, prune_star_graphs, select_objects
from adamap.control.synthetic import grid_town

CAR = [4.5, 1.8, 1.5]


def _row(xs, *, y=0.0):
    return ObjectBoxes([[x, y, 0.75] for x in xs], [CAR] * len(xs), [0.0] * len(xs))


def test_nearer_objects_get_more_points_and_occluded_ones_fewer():
    lidar = LidarConfig()
    eye = np.array([[0.0, 0.0, 2.5]])
    near, far = _row([10.0]), _row([20.0])
    near_points = predict_points(objects=near, viewers_m=eye, occluders=near, lidar=lidar).sum()
    far_points = predict_points(objects=far, viewers_m=eye, occluders=far, lidar=lidar).sum()
    both = _row([10.0, 20.0])
    hidden = predict_points(objects=far, viewers_m=eye, occluders=both, lidar=lidar).sum()
    beyond = predict_points(objects=_row([60.0]), viewers_m=eye, occluders=_row([60.0]), lidar=lidar).sum()
    assert near_points > 2 * far_points > 0
    assert hidden < 0.5 * far_points
    assert beyond == 0


def test_only_the_faces_towards_the_viewer_get_points():
    points = predict_points(objects=_row([10.0]), viewers_m=np.array([[0.0, 0.0, 2.5]]), occluders=_row([]), lidar=LidarConfig())
    # the car faces +x; the viewer sees its back (the two rear sub-spaces) and a little of the roof
    rear, front = points[0, 0, :2], points[0, 0, 2:]
    assert (rear > 5 * front).all() and (front > 0).all()


def test_pruning_keeps_the_threshold_and_breaks_ties_by_vehicle_id():
    values = np.array([[[600.0], [600.0], [600.0], [0.0], [100.0]]])  # (K=1, V=5, Q=1)
    kept = prune_star_graphs(values, np.array([1, 2, 3, 4, 5]), threshold=1024)[0, :, 0]
    assert kept.tolist() == [True, True, False, False, False]
    assert values[0, kept, 0].sum() >= 1024
    few = prune_star_graphs(np.array([[[300.0], [200.0], [0.0]]]), np.array([7, 8, 9]), threshold=1024)[0, :, 0]
    assert few.tolist() == [True, True, False]


def _frame_selection(scene, config):
    viewers = {int(v): scene.lidar_m[v] for v in scene.cav_ids}
    lidar = LidarConfig()
    seen_by = {}
    kept_by = {}
    for ego in scene.cav_ids:
        distance = np.linalg.norm(scene.boxes.centers_m[:, :2] - scene.lidar_m[ego, :2], axis=1)
        candidates = np.flatnonzero(distance <= lidar.range_m)
        candidates = candidates[candidates != ego]
        points = predict_points(objects=scene.boxes.take(candidates), viewers_m=scene.lidar_m[ego : ego + 1], occluders=scene.boxes, lidar=lidar)
        detected = candidates[points.sum(axis=(1, 2)) > 0]
        result = select_objects(ego_id=int(ego), objects=scene.boxes.take(detected), viewers=viewers, occluders=scene.boxes, config=config)
        for slot, object_index in enumerate(detected):
            seen_by.setdefault(int(object_index), set()).add(int(ego))
            if result.keep[slot]:
                kept_by.setdefault(int(object_index), set()).add(int(ego))
            assert set(result.kept_viewers[slot]) <= set(viewers)
    return seen_by, kept_by


def test_a_whole_frame_of_150_cavs_keeps_every_seen_object_and_removes_duplicates():
    scene = grid_town(vehicles=300, cavs=150, seed=2)
    seen_by, kept_by = _frame_selection(scene, ControlConfig())
    missing = [obj for obj in seen_by if not kept_by.get(obj)]
    assert not missing
    seen, kept = sum(map(len, seen_by.values())), sum(map(len, kept_by.values()))
    assert kept < seen


def test_more_viewers_more_removed():
    target = _row([0.0])
    config = ControlConfig()

    def removed(count):
        angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
        viewers = {i: np.array([8 * np.cos(a), 8 * np.sin(a), 2.5]) for i, a in enumerate(angles)}
        result = select_objects(ego_id=0, objects=target, viewers=viewers, occluders=target, config=config)
        return count - len(result.kept_viewers[0])

    assert removed(2) <= removed(6) < removed(16)


def test_every_viewer_of_an_object_agrees_and_the_kept_points_meet_the_threshold():
    target = _row([0.0])
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    viewers = {10 + i: np.array([7 * np.cos(a), 7 * np.sin(a), 2.5]) for i, a in enumerate(angles)}
    config = ControlConfig()
    results = {ego: select_objects(ego_id=ego, objects=target, viewers=viewers, occluders=target, config=config) for ego in viewers}
    kept_lists = {tuple(result.kept_viewers[0]) for result in results.values()}
    assert len(kept_lists) == 1
    keepers = {ego for ego, result in results.items() if result.keep[0]}
    assert keepers == set(next(iter(kept_lists)))
    any_result = next(iter(results.values()))
    points, edges = any_result.predicted_points[0], any_result.kept_edges[0]
    for q in range(config.subspaces):
        total = points[:, q].sum()
        assert (points[:, q] * edges[:, q]).sum() >= min(total, config.density_threshold)


def test_an_object_no_cav_is_predicted_to_see_is_kept_by_its_detector():
    far = _row([45.0], y=45.0)
    result = select_objects(ego_id=1, objects=far, viewers={1: np.zeros(3) + [0, 0, 2.5]}, occluders=far, config=ControlConfig())
    assert result.keep[0]


def test_selection_refuses_an_ego_that_is_not_a_viewer():
    with pytest.raises(ValueError):
        select_objects(ego_id=5, objects=_row([3.0]), viewers={1: np.zeros(3)}, occluders=_row([]), config=ControlConfig())
