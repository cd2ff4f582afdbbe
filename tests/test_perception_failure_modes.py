"""Failure modes found in the town bench, each fixed in the detector, the box fit or the
tracker: a turning vehicle boxed at its old heading, a track born with length and width
swapped, a track's prior that no longer fits what it covers, a vehicle split on the grid,
the top of a face seen over an occluder, a car taken for a bus because a wrong heading made
it look wide, and the tracker's own time for 30 objects."""

import numpy as np
import pytest

from adamap.config import PerceptionConfig
from adamap.perception.bench import bench_tracker
from adamap.perception.boxfit import VEHICLE_TYPES, classify, classify_many, fit_box
from adamap.perception.detection import ClusterDetector, TrackPriors, prior_heading
from adamap.perception.tracker import Boxes, MultiObjectTracker, learned_size, learned_sizes, plausible_extents, smooth_yaw
from tests.test_perception_boxfit import visible_faces
from tests.test_perception_fast_paths import FlatGround, scan_frame

STEP_NS = 100_000_000




def _prior(center, size, yaw, label, headed):
    return TrackPriors(np.array([[*center, size[2] / 2]]), np.array([size]), np.array([yaw]), [label], np.array([headed]))


def test_a_turning_vehicle_is_boxed_at_its_points_heading_not_its_old_course():
    # A truck 20 degrees into a turn; its track's course (the velocity) still says 0.
    yaw = np.radians(20.0)
    points = visible_faces([25.0, 8.0], 7.2, 2.3, 2.6, yaw)
    assert abs(prior_heading(points, 0.0, headed=True) - yaw) < np.radians(1.5)
    detection = ClusterDetector().detect(
        scan_frame(points), background=FlatGround(), priors=_prior([25.0, 8.0], [7.2, 2.3, 2.6], 0.0, "truck", True)
    )[0]
    assert abs(detection.yaw_rad - yaw) < np.radians(1.5)
    assert detection.size_m[1] < 2.5  # boxed at the old course, its width would read 4.6 m


def test_points_overrule_a_track_whose_length_and_width_are_swapped():
    # The track was born from the rear face of a car seen end-on and took its axes crosswise.
    points = visible_faces([-4.5, 3.5], 4.4, 1.9, 1.6, np.pi)
    assert abs(np.sin(prior_heading(points, np.pi / 2, headed=False))) < 0.05
    detection = ClusterDetector().detect(
        scan_frame(points), background=FlatGround(), priors=_prior([-4.0, 3.5], [4.65, 1.82, 1.46], np.pi / 2, "sedan", False)
    )[0]
    assert np.linalg.norm(detection.center_m[:2] - [-4.5, 3.5]) < 0.15
    assert abs(np.sin(detection.yaw_rad)) < 0.05


def test_a_track_group_whose_box_is_no_vehicle_gives_its_cluster_back():
    # A track that learned a wrong size (longer than any vehicle) covers a car: the car is
    # still detected, fitted on its own.
    points = visible_faces([20.0, 5.0], 4.6, 1.8, 1.45, 0.0)
    priors = _prior([20.0, 5.0], [15.0, 2.5, 3.1], 0.0, "bus", False)
    detections = ClusterDetector().detect(scan_frame(points), background=FlatGround(), priors=priors)
    assert len(detections) == 1
    assert np.linalg.norm(detections[0].center_m[:2] - [20.0, 5.0]) < 0.15
    assert detections[0].label == "sedan"


def test_a_fragment_close_to_a_vehicle_joins_it():
    # A car's near end comes apart on the grid (a 0.65 m gap along its side): without joining,
    # the near end is a car of its own and the rest is boxed away from it, short of the car.
    center = np.array([3.0, -14.0])
    points = visible_faces(center, 4.5, 1.9, 1.4, np.pi / 2, spacing=0.1)
    gap = (points[:, 1] > -12.6) & (points[:, 1] < -11.95)
    points = points[~gap]
    detections = ClusterDetector().detect(scan_frame(points), background=FlatGround())
    assert len(detections) == 1
    assert len(detections[0].point_indices) == len(points)
    assert np.linalg.norm(detections[0].center_m[:2] - center) < 0.15


def test_the_top_of_a_face_seen_over_an_occluder_grows_away_from_the_sensor():
    # Only the upper half metre of a van's rear face shows over a car in front of it.
    center = np.array([37.6, 0.0])
    face = visible_faces(center, 4.9, 1.9, 2.1, 0.0)
    top = face[face[:, 2] > 1.6]
    assert np.ptp(top[:, 0]) < 0.01
    box = fit_box(top, ground_z=0.0)
    assert np.linalg.norm(box.center_m[:2] - center) < 0.4
    assert abs(np.sin(box.yaw_rad)) < 0.05


def test_a_low_vehicle_that_looks_wide_is_no_bus():
    assert classify(4.4, 2.6, 1.5) != "bus"  # a car boxed 10 degrees off its heading
    assert classify(10.5, 2.5, 3.1) == "bus"
    assert classify(6.8, 2.52, 3.1) == "bus"
    # A van seen along 2.6 m of its side (the rest hidden) and its rear: the side is wider than
    # any truck, on a vehicle lower than a bus, so it is the van's length.
    van = visible_faces([43.4, 15.6], 5.5, 2.0, 2.2, np.pi / 2)
    van = van[van[:, 1] < 15.6 - 2.75 + 2.6]  # the rest of its side hidden
    box = fit_box(van, ground_z=0.0)
    assert box.label != "bus"
    assert abs(np.cos(box.yaw_rad)) < 0.05


def test_implausible_extents_teach_a_track_no_size():
    seen = np.array([[4.4, 1.9, 1.5], [4.4, 2.6, 1.5], [10.5, 3.3, 3.1], [11.0, 2.52, 3.1]])
    assert plausible_extents(seen).tolist() == [True, False, False, True]
    tracker = MultiObjectTracker(PerceptionConfig())
    for step, visible in enumerate([seen[0], seen[1], seen[0]]):
        tracker.predict(step * STEP_NS)
        tracker.update(Boxes(np.array([[0.0, 0.0, 0.75]]), np.array([[4.65, 1.82, 1.46]]), np.zeros(1), ["sedan"], np.ones(1), visible[None, :]))
    tracks = tracker.snapshot()
    assert tracks.labels == ["sedan"] and tracks.sizes[0, 1] < 2.0


def test_a_swapped_track_heading_is_repaired_with_its_extents():
    track_yaw = np.array([np.pi / 2, np.pi / 2, 0.0])
    measured = np.array([0.02, 0.02, 0.02])
    velocity = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 0.0]])
    certain = np.array([True, False, False])
    yaw, swapped = smooth_yaw(track_yaw, measured, velocity, weight=0.3, certain=certain)
    assert swapped.tolist() == [True, True, False]
    assert abs(yaw[0] - 0.02) < 1e-9  # a box whose points show a side longer than any width
    assert abs(yaw[1]) < 1e-9  # a moving track: along its velocity
    assert abs(yaw[2] - 0.006) < 1e-9  # smoothed as usual
    tracker = MultiObjectTracker(PerceptionConfig())
    for step in range(4):  # born crosswise from a rear face, then seen along its 4.4 m side
        visible = np.array([[0.3, 1.9, 1.5]]) if step == 0 else np.array([[4.4, 1.9, 1.5]])
        yaw_seen = np.pi / 2 if step == 0 else 0.0
        tracker.predict(step * STEP_NS)
        tracker.update(Boxes(np.array([[0.0, 0.0, 0.75]]), np.array([[4.65, 1.82, 1.46]]), np.array([yaw_seen]), ["sedan"], np.ones(1), visible))
    tracks = tracker.snapshot()
    assert abs(np.sin(tracks.yaws[0])) < 0.05 and tracks.sizes[0, 1] < 2.0


def test_vectorised_size_learning_agrees_with_the_scalar_rules():
    rng = np.random.default_rng(4)
    extents = np.column_stack([rng.uniform(0.2, 12.0, 300), rng.uniform(0.2, 2.8, 300), rng.uniform(0.5, 3.3, 300)])
    codes = classify_many(extents)
    assert [VEHICLE_TYPES[c] for c in codes] == [classify(*e) for e in extents]
    expected = np.array([learned_size(e, VEHICLE_TYPES[c]) for e, c in zip(extents, codes)])
    assert np.allclose(learned_sizes(extents, codes), expected)


def test_the_tracker_alone_takes_about_a_millisecond_for_30_objects():
    figures = bench_tracker(objects=30, frames=40)
    assert figures["objects"] == 30 and figures["tracks_mean"] == pytest.approx(30.0)
    assert 0.0 < figures["time_ms_median"] < 5.0  # the target is 1 ms; a shared machine gets slack here
