"""Where2comm's blind-spot areas: the shadow geometry, the policy, the wire and the edge."""

import numpy as np
import pytest
import torch

from adamap.config import AdaMapConfig, replace
from adamap.control import ObjectBoxes, RatePredictor
from adamap.control.areas import points_in_blind_cells, shadow_profiles
from adamap.mapping.local_map import LocalMap
from adamap.policies import DecisionContext, make_policy
from adamap.schema import VehicleReport
from adamap.shapes import decode_raw, encode_raw
from channel_emulator.routing import routing_fields

CAR = [4.0, 2.0, 1.5]


def _blind(points_xy, *, viewers_xy, boxes, range_m=50.0, cell_m=1.0):
    return points_in_blind_cells(np.asarray(points_xy, float), viewers_xy=np.asarray(viewers_xy, float), occluders=boxes,
                                 range_m=range_m, cell_m=cell_m)


def test_a_box_hides_what_lies_behind_it_and_nothing_else():
    box = ObjectBoxes([[10.0, 0.0, 0.75]], [CAR], [0.0])  # its corners span about +-5.2 degrees from the origin
    points = [[20.3, 0.2], [20.3, 4.0], [5.3, 0.2], [40.3, 0.4], [60.3, 0.2], [-20.3, 0.2]]
    blind = _blind(points, viewers_xy=[[0.0, 0.0]], boxes=box)
    assert blind.tolist() == [True, False, False, True, False, False]  # behind / beside / before / far behind / beyond range / other side


def test_a_shadow_starts_at_the_nearest_corner_and_spans_the_corners():
    box = ObjectBoxes([[10.0, 0.0, 0.75]], [CAR], [0.0])
    shadow = shadow_profiles(np.zeros((1, 2)), box, range_m=50.0, bins=360)[0]
    assert shadow[0] == pytest.approx(np.hypot(8.0, 1.0))
    covered = np.flatnonzero(np.isfinite(shadow))
    half_angle_deg = np.degrees(np.arctan2(1.0, 8.0))  # the near corners are the widest
    assert set(covered) == set(range(0, int(half_angle_deg) + 1)) | set(range(360 - int(half_angle_deg) - 1, 360))


def test_a_shadow_behind_the_viewer_wraps_around_the_azimuth():
    box = ObjectBoxes([[-10.0, 0.0, 0.75]], [CAR], [0.0])  # at a bearing of pi, where the angle wraps
    assert _blind([[-20.3, 0.2], [-20.3, -0.2], [20.3, 0.2]], viewers_xy=[[0.0, 0.0]], boxes=box).tolist() == [True, True, False]


def test_the_viewers_own_body_casts_no_shadow_and_the_nearer_occluder_wins():
    own = ObjectBoxes([[0.5, 0.0, 0.75]], [CAR], [0.0])
    assert not _blind([[20.3, 0.2]], viewers_xy=[[0.0, 0.0]], boxes=own).any()
    beside = ObjectBoxes([[0.5, 1.6, 0.75]], [CAR], [0.0])  # a car alongside, its centre nearer than its half-diagonal
    assert _blind([[4.8, 15.3]], viewers_xy=[[0.0, 0.0]], boxes=beside).tolist() == [True]
    two = ObjectBoxes([[10.0, 0.0, 0.75], [30.0, 0.0, 0.75]], [CAR, CAR], [0.0, 0.0])
    shadow = shadow_profiles(np.zeros((1, 2)), two, range_m=50.0, bins=360)[0]
    assert shadow[0] == pytest.approx(np.hypot(8.0, 1.0))
    assert _blind([[20.3, 0.2]], viewers_xy=[[0.0, 0.0]], boxes=two).tolist() == [True]


def test_a_cell_is_sent_when_any_neighbour_cannot_see_it():
    box = ObjectBoxes([[10.0, 0.0, 0.75]], [CAR], [0.0])
    points = [[20.3, 0.2], [20.7, 0.6]]  # the same 1 m cell
    assert _blind(points, viewers_xy=[[20.0, 30.0]], boxes=box).tolist() == [False, False]
    assert _blind(points, viewers_xy=[[20.0, 30.0], [0.0, 0.0]], boxes=box).tolist() == [True, True]


def _context(scan):
    objects = ObjectBoxes([[10.0, 0.0, 0.75]], [CAR], [0.0])
    rates = RatePredictor()
    rates.observe_rate(1e6)
    return DecisionContext(vehicle_id=0, objects=objects, num_points=np.array([200]), rates=rates,
                           viewers={0: np.array([30.0, 0.0, 2.0]), 1: np.array([0.0, 0.0, 2.0]), 2: np.array([500.0, 0.0, 2.0])},
                           scan_xy_m=scan[:, :2])


def test_where2comm_sends_the_scan_points_of_its_neighbours_blind_spots():
    scan = np.array([[20.3, 0.2, 0.0], [20.3, 8.0, 0.0], [25.0, -0.3, 1.0]])  # CAV 1 sees the second only
    decision = make_policy("where2comm").decide(_context(scan))
    assert decision.send_scan.tolist() == [True, False, True]
    assert make_policy("vips").decide(_context(scan)).send_scan is None
    assert make_policy("where2comm").wants_scan and not make_policy("adamap").wants_scan


def _report(area_points):
    return VehicleReport(vehicle_id=3, frame=1, stamp_ns=10, ego_pose=np.array([5.0, 6.0, 2.0, 0, 0, 0]),
                         ego_velocity_mps=np.zeros(3), timings_ms={"compute_ms": 1.0}, compute_clock="thread_cpu",
                         policy="where2comm", objects=[], area_points=area_points)


def test_area_points_travel_in_the_report_and_only_when_there_are_some():
    points = np.array([[7.0, 8.0, 1.0], [9.5, 6.0, 0.5]])
    payload = _report(encode_raw(points, center=np.zeros(3), codec="zstd-float32")).encode()
    decoded = VehicleReport.decode(payload)
    assert np.allclose(decode_raw(decoded.area_points, center=np.zeros(3), codec="zstd-float32"), points)
    assert routing_fields(payload).vehicle_id == 3
    without = _report(None).encode()
    assert VehicleReport.decode(without).area_points is None and b"area_points" not in without
    assert routing_fields(without).frame == 1


def test_the_edge_counts_area_points_and_refuses_a_malformed_block_but_keeps_the_report():
    from adamap.edge import EdgeRuntime
    from adamap.representation.model import TunnelVAE
    from adamap.representation.runtime import Representation
    from adamap.schema import DeliveredReport
    from adamap.shapes import ShapeDecoder

    edge = EdgeRuntime(AdaMapConfig(), decoder=ShapeDecoder(Representation(TunnelVAE())))

    def delivered(report):
        payload = report.encode()
        return DeliveredReport(vehicle_id=3, frame=1, report=payload, size_bytes=len(payload), delay_ms=5.0,
                               delay_parts_ms={}, sinr_db=20.0, rate_bps=1e6, lost=False)

    good = edge.arrival(delivered(_report(encode_raw(np.ones((7, 3)), center=np.zeros(3), codec="zstd-float32"))))
    assert good.area_points == 7
    bad = edge.arrival(delivered(_report(b"not zstd")))
    assert bad is not None and bad.report is not None and bad.area_points == 0
    assert edge.refusals.total == 1


def test_a_where2comm_vehicle_of_the_town_sends_area_points():
    from adamap.representation.model import TunnelVAE
    from adamap.representation.runtime import Representation
    from adamap.vehicle import VehicleRuntime
    from adamap.world.sources import open_source

    torch.manual_seed(0)
    source = open_source("town", seed=0, cavs=8, frames=2)
    config = replace(AdaMapConfig(), fleet__policy="where2comm", fleet__cavs=8)
    runtimes = [VehicleRuntime(v, source=source, config=config, representation=Representation(TunnelVAE())) for v in range(8)]
    local_map = LocalMap()
    first = [runtime.step(0, stamp_ns=0, local_map=local_map)[0] for runtime in runtimes]
    assert all(report.area_points is None for report in first)  # no neighbour known yet
    from adamap.schema import MapUpdate, VehicleState
    local_map.apply(MapUpdate(frame=0, stamp_ns=0, kind="snapshot", cell_id=0, objects=[], removed=[], vehicles=[
        VehicleState(vehicle_id=r.vehicle_id, pose=r.ego_pose.astype(np.float32), frame=0, transmission_ms=1.0, edge_ms=1.0,
                     size_bytes=100, rate_bps=1e6) for r in first], edge_ms=1.0))
    sizes = []
    for runtime in runtimes:
        report = runtime.step(1, stamp_ns=100_000_000, local_map=local_map)[0]
        if report.area_points is not None:
            points = decode_raw(report.area_points, center=np.zeros(3), codec="zstd-float32", max_points=1 << 20)
            assert np.isfinite(points).all() and len(points) > 0
            sizes.append(len(report.encode()))
    assert sizes, "no CAV of the town had a neighbour's blind spot in view"
