"""The Kalman tracker: agreement with filterpy, constant-velocity and turning targets,
association of crossing targets, birth and death."""

import numpy as np
from filterpy.kalman import KalmanFilter

from adamap.config import PerceptionConfig
from adamap.perception import kalman
from adamap.perception.association import associate
from adamap.perception.tracker import Boxes, MultiObjectTracker

STEP_NS = 100_000_000


def boxes_at(xy):
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = len(xy)
    return Boxes(np.column_stack([xy, np.full(n, 0.7)]), np.tile([4.6, 1.8, 1.45], (n, 1)), np.zeros(n), ["sedan"] * n, np.ones(n))


def test_pure_functions_agree_with_filterpy():
    model = kalman.constant_velocity(0.1, accel_noise=2.0, measurement_noise_m=0.15)
    x, P = kalman.initial_state([[1.0, 2.0]], position_std_m=0.15)
    reference = KalmanFilter(dim_x=4, dim_z=2)
    reference.x, reference.P = x[0].copy(), P[0].copy()
    reference.F, reference.Q, reference.H, reference.R = model.F, model.Q, model.H, model.R
    rng = np.random.default_rng(0)
    for step in range(10):
        z = np.array([1.0 + step, 2.0 - 0.5 * step]) + rng.normal(0, 0.1, 2)
        x, P = kalman.predict(x, P, model.F, model.Q)
        reference.predict()
        x, P = kalman.update(x, P, z[None], model.H, model.R)
        reference.update(z)
        assert np.allclose(x[0], reference.x) and np.allclose(P[0], reference.P)


def test_constant_velocity_target_is_predicted_closely():
    tracker = MultiObjectTracker(PerceptionConfig())
    velocity = np.array([12.0, -3.0])
    for step in range(20):
        truth = np.array([5.0, 5.0]) + velocity * step * 0.1
        predicted = tracker.predict(step * STEP_NS)
        if step >= 5:
            assert np.linalg.norm(predicted.centers[0, :2] - truth) < 0.1
        tracker.update(boxes_at(truth))
    assert len(tracker) == 1
    assert np.allclose(tracker.snapshot().velocities[0, :2], velocity, atol=0.2)


def test_turning_target_stays_within_the_rle_threshold():
    tracker = MultiObjectTracker(PerceptionConfig())
    speed, yaw_rate = 10.0, 0.4  # a 25 m radius turn
    errors = []
    for step in range(40):
        t = step * 0.1
        truth = speed / yaw_rate * np.array([np.sin(yaw_rate * t), 1 - np.cos(yaw_rate * t)])
        predicted = tracker.predict(step * STEP_NS)
        if step >= 5:
            errors.append(np.linalg.norm(predicted.centers[0, :2] - truth))
        tracker.update(boxes_at(truth))
    assert max(errors) < 0.3
    assert tracker.snapshot().track_ids.tolist() == [0]


def test_crossing_targets_keep_their_tracks():
    tracker = MultiObjectTracker(PerceptionConfig(gate_m=3.0))
    ids = []
    for step in range(30):
        t = step * 0.1
        a = np.array([-15.0 + 10.0 * t, -1.0 + 0.0 * t])  # eastbound
        b = np.array([15.0 - 10.0 * t, 1.0])  # westbound, 2 m to the side: they pass at t = 1.5 s
        tracker.predict(step * STEP_NS)
        result = tracker.update(boxes_at([a, b] if step % 2 else [b, a]))
        ordered = result.detection_track_ids if step % 2 else result.detection_track_ids[::-1]
        ids.append(tuple(ordered))
    assert len(set(ids)) == 1 and len(set(ids[0])) == 2


def test_association_is_gated_and_optimal():
    result = associate([[0, 0], [10, 0]], [[10.5, 0], [0.4, 0], [50, 50]], gate_m=3.0)
    assert sorted(map(tuple, result.pairs.tolist())) == [(0, 1), (1, 0)]
    assert result.unmatched_detections.tolist() == [2]
    assert result.unmatched_tracks.tolist() == []


def test_tracks_are_born_and_die():
    config = PerceptionConfig(track_max_misses=2)
    tracker = MultiObjectTracker(config)
    tracker.predict(0)
    tracker.update(boxes_at([[0, 0], [20, 0]]))
    assert len(tracker) == 2
    for step in range(1, 5):
        tracker.predict(step * STEP_NS)
        tracker.update(boxes_at([[0, 0]]))
    assert tracker.snapshot().track_ids.tolist() == [0]


def test_a_track_learns_its_size_from_the_largest_seen_extents():
    tracker = MultiObjectTracker(PerceptionConfig())
    truck = np.array([7.2, 2.3, 2.6])
    seen = [np.array([1.0, 2.3, 2.6]), truck, np.array([2.0, 2.3, 2.6])]  # end-on, side-on, end-on
    for step, visible in enumerate(seen):
        tracker.predict(step * STEP_NS)
        tracker.update(Boxes(np.array([[0.0, 0.0, 1.3]]), np.array([[6.8, 2.3, 2.6]]), np.zeros(1), ["truck"], np.ones(1), visible[None, :]))
    tracks = tracker.snapshot()
    assert np.allclose(tracks.sizes[0], truck)
    assert tracks.labels == ["truck"]


def test_seen_extents_never_exceed_the_body_types_limit():
    tracker = MultiObjectTracker(PerceptionConfig())
    tracker.predict(0)
    tracker.update(Boxes(np.array([[0.0, 0.0, 0.7]]), np.array([[4.6, 1.8, 1.45]]), np.zeros(1), ["sedan"], np.ones(1), np.array([[4.6, 1.8, 1.45]])))
    tracker.predict(STEP_NS)
    unseen = np.full((1, 3), np.nan)  # a re-fit inside the track's own box teaches nothing
    tracker.update(Boxes(np.array([[0.0, 0.0, 0.7]]), np.array([[5.2, 1.8, 1.45]]), np.zeros(1), ["sedan"], np.ones(1), unseen))
    assert np.allclose(tracker.snapshot().sizes[0], [4.6, 1.8, 1.45])

