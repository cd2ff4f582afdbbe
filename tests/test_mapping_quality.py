"""Map quality against ground truth."""

import numpy as np

from adamap.config import MappingConfig
from adamap.mapping import GlobalMap, IdentityTracker, map_quality
from adamap.representation.losses import cd_l1 as chamfer_l1
from adamap.mapping.quality import box_to_world
from adamap.mapping.synthetic import SyntheticTraffic, box_surface_cloud, frame_stamp_ns, observe
from adamap.schema import MapObject


def test_chamfer_l1_of_a_shift():
    a = np.zeros((1, 3))
    b = np.array([[0.3, 0.0, 0.0]])
    assert chamfer_l1(a, b) == 0.3


def test_quality_of_a_synthetic_map():
    scene = SyntheticTraffic(num_vehicles=60, area_m=150.0, seed=1)
    cavs = np.arange(20)
    gmap, tracker = GlobalMap(MappingConfig()), IdentityTracker()
    rng = np.random.default_rng(0)
    surfaces = {}

    def true_surface(vehicle_id):
        truth = scene.truth(4)
        row = truth.index_of(vehicle_id)
        cloud = surfaces.setdefault(vehicle_id, box_surface_cloud(rng, viewpoint_box=None, points=3000, noise=0.0))
        return box_to_world(cloud, center_m=truth.centers[row], yaw_rad=truth.yaws[row], size_m=truth.sizes[row])

    for frame in range(5):
        truth = scene.truth(frame)
        gmap.ingest(frame=frame, stamp_ns=frame_stamp_ns(frame), observations=observe(truth, cavs, frame=frame, per_cav=40))
        result = map_quality(gmap.map_objects(full_shapes=True), truth, truth.centers[cavs], tracker=tracker,
                             true_surface=true_surface if frame == 4 else None, stamp_ns=frame_stamp_ns(frame))
    assert result["relevant"] > 20 and result["completeness"] > 0.9
    assert result["position_error_mean_m"] < 0.3 and result["position_error_p95_m"] < 0.6
    assert result["identity_switches_total"] <= 2
    # the fused clouds cover the sides seen so far: within a few decimetres of the whole true surface
    assert result["shapes_scored"] == result["in_map"] and result["shape_cd_l1_true_box_m_mean"] < 0.3
    assert result["shape_cd_l1_m_mean"] < result["shape_cd_l1_true_box_m_mean"] + 0.15


def test_identity_switch_is_counted():
    tracker = IdentityTracker()
    assert tracker.update({1: 10, 2: 11}) == 0
    assert tracker.update({1: 11, 2: 10}) == 2
    assert tracker.switches == 2


def test_vehicles_far_from_every_cav_do_not_count():
    from adamap.world.source import GroundTruthBoxes

    truth = GroundTruthBoxes(np.array([5, 6]), np.array([[0.0, 0, 0], [500.0, 0, 0]]), np.ones((2, 3)), np.zeros(2),
                             np.zeros((2, 3)), np.zeros(2, np.int64))
    objects = [MapObject(object_id=0, center_m=np.array([0.5, 0.0, 0.0]))]
    result = map_quality(objects, truth, np.array([[10.0, 0.0]]))
    assert result["relevant"] == 1 and result["completeness"] == 1.0 and result["position_error_mean_m"] == 0.5
