"""Box fitting on synthetic clusters of known pose, and the detector on ray-cast scenes."""

import numpy as np
import pytest

from adamap.perception.boxfit import SIZE_PRIORS_M, classify, complete_extent, fit_box, lshape_yaw, typical_size
from adamap.perception.detection import ClusterDetector
from adamap.perception.synthetic import FlatGround, scan_boxes, truth_boxes


def visible_faces(center_xy, length, width, height, yaw, *, spacing=0.1, sensor=(0.0, 0.0)):
    """Points on the faces of a box that face a sensor at `sensor` (a convex box hides the rest)."""
    rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    points = []
    for axis, half, other in ((0, length / 2, width / 2), (1, width / 2, length / 2)):
        for sign in (-1, 1):
            normal = rotation[:, axis] * sign
            face_center = np.asarray(center_xy) + normal * half
            if normal @ (np.asarray(sensor) - face_center) <= 0:
                continue
            along = np.arange(-other, other + 1e-9, spacing)
            up = np.arange(0.3, height + 1e-9, spacing)
            a, u = np.meshgrid(along, up)
            tangent = rotation[:, 1 - axis]
            xy = face_center + a.reshape(-1, 1) * tangent
            points.append(np.column_stack([xy, u.ravel()]))
    return np.concatenate(points)


@pytest.mark.parametrize("yaw", [0.0, 0.3, 0.8, 1.4, -0.6])
def test_lshape_recovers_heading_modulo_90(yaw):
    points = visible_faces([12.0, 5.0], 4.6, 1.8, 1.5, yaw)
    found = lshape_yaw(points[:, :2])
    assert abs(((found - yaw) + np.pi / 4) % (np.pi / 2) - np.pi / 4) < np.radians(1.5)


@pytest.mark.parametrize("center,yaw", [([12.0, 5.0], 0.3), ([-8.0, 9.0], 1.1), ([15.0, -15.0], -0.4)])
def test_full_l_fit_places_centre_and_size(center, yaw):
    box = fit_box(visible_faces(center, 4.6, 1.8, 1.5, yaw), ground_z=0.0)
    assert np.linalg.norm(box.center_m[:2] - center) < 0.1
    assert np.allclose(box.size_m[:2], [4.6, 1.8], atol=0.15)
    assert abs(((box.yaw_rad - yaw) + np.pi / 2) % np.pi - np.pi / 2) < np.radians(2)
    assert box.label == "sedan"
    assert box.center_m[2] == pytest.approx(box.size_m[2] / 2)


def test_half_seen_car_centre_is_the_cars_not_the_points():
    # Seen from straight behind: only the rear face, 1.8 m wide, 20 m ahead along the car's axis.
    center, yaw = np.array([20.0, 0.0]), 0.0
    points = visible_faces(center, 4.6, 1.8, 1.45, yaw)
    assert np.ptp(points[:, 0]) < 0.01  # one face
    box = fit_box(points, ground_z=0.0)
    centroid_error = np.linalg.norm(points[:, :2].mean(axis=0) - center)
    assert centroid_error > 2.0
    assert np.linalg.norm(box.center_m[:2] - center) < 0.15
    assert abs(np.sin(box.yaw_rad - yaw)) < 0.05  # length along the viewing ray


def test_side_seen_car_is_grown_away_from_sensor():
    center = np.array([0.0, 10.0])
    points = visible_faces(center, 4.6, 1.8, 1.45, 0.0)  # only the side facing the sensor at y = 9.1
    box = fit_box(points, ground_z=0.0)
    assert np.linalg.norm(box.center_m[:2] - center) < 0.15


def test_complete_extent_keeps_the_near_face():
    assert complete_extent(5.0, 5.1, 4.0) == (5.0, 9.0)
    assert complete_extent(-5.1, -5.0, 4.0) == (-9.0, -5.0)
    assert complete_extent(-1.0, 3.0, 4.0) == (-1.0, 3.0)


def test_classify_by_size():
    assert classify(4.5, 1.8, 1.45) == "sedan"
    assert classify(4.6, 1.9, 1.8) == "suv"
    assert classify(5.2, 2.0, 2.2) == "van"
    assert classify(10.5, 2.5, 3.1) == "bus"
    assert set(SIZE_PRIORS_M) == {"sedan", "suv", "van", "truck", "bus"}


def test_detector_finds_ray_cast_vehicles():
    truth = truth_boxes(
        [[10, 3], [-15, -4], [6, -12], [-5, 14]],
        [[4.6, 1.8, 1.45], [4.8, 1.9, 1.75], [11.0, 2.5, 3.1], [5.2, 2.0, 2.2]],
        [0.3, 1.2, 0.1, -0.7],
    )
    frame = scan_boxes(truth, channels=32, azimuth_steps=1024)
    for background in (FlatGround(), None):
        detections = ClusterDetector().detect(frame, background=background)
        centers = np.array([d.center_m for d in detections])
        for vehicle, center in enumerate(truth.centers):
            distance = np.linalg.norm(centers[:, :2] - center[:2], axis=1)
            best = int(np.argmin(distance))
            assert distance[best] < 0.3
            assert abs(centers[best, 2] - (center[2] - 2.5)) < 0.2  # LiDAR frame: sensor 2.5 m up
            above_ground = frame.points_in_lidar[:, 2] + 2.5 > 0.25
            hits = np.flatnonzero((frame.hit_vehicle == vehicle) & above_ground)
            overlap = np.intersect1d(detections[best].point_indices, hits)
            assert len(overlap) >= 0.9 * len(hits)
        labels = {detections[int(np.argmin(np.linalg.norm(centers[:, :2] - c[:2], axis=1)))].label for c in truth.centers}
        assert "bus" in labels and "sedan" in labels


def test_classify_tells_tall_trucks_from_buses_by_width_and_length():
    assert classify(6.8, 2.3, 3.1) == "truck"  # a tall box truck is no bus
    assert classify(6.8, 2.52, 3.1) == "bus"  # wider than any truck
    assert classify(9.0, 2.3, 3.0) == "bus"  # longer than any truck


def test_low_and_tall_trucks_grow_to_different_lengths():
    assert typical_size("truck", 1.9)[0] < typical_size("truck", 2.6)[0]
    assert np.allclose(typical_size("sedan", 1.4), SIZE_PRIORS_M["sedan"])


def test_roof_only_view_is_grown_on_both_sides():
    # Only the middle of a car's roof shows over a vehicle in front: its centre is the roof's.
    center = np.array([25.0, 0.0])
    roof = np.array([[x, y, 1.4] for x in np.arange(24.3, 25.7, 0.1) for y in np.arange(-0.8, 0.8, 0.1)])
    box = fit_box(roof, ground_z=0.0)
    assert np.linalg.norm(box.center_m[:2] - center) < 0.1
    # The same points low on the body are its near end: the box grows away from the sensor.
    low = roof - [0.0, 0.0, 1.0]
    assert fit_box(low, ground_z=0.0).center_m[0] > center[0] + 1.0


def test_a_learned_size_grows_any_shorter_extent():
    points = visible_faces([20.0, 0.0], 7.2, 2.3, 2.6, 0.0)  # the rear face of a 7.2 m truck
    box = fit_box(points, ground_z=0.0, label="truck", yaw_rad=0.0, size_m=np.array([7.2, 2.3, 2.6]))
    assert box.center_m[0] == pytest.approx(20.0, abs=0.1)
    assert box.size_m[0] == pytest.approx(7.2)
