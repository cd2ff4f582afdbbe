"""The vehicle runtime in-process: a CAV of the real town localizes, decides, encodes and reports."""

import math

import numpy as np
import pytest
import torch

from adamap.config import AdaMapConfig, replace
from adamap.mapping.local_map import LocalMap
from adamap.representation.model import TunnelVAE
from adamap.representation.runtime import Representation
from adamap.schema import MapObject, MapUpdate, VehicleReport, VehicleState
from adamap.vehicle import VehicleRuntime, ego_pose, shared_boxes
from adamap.world.sources import open_source


@pytest.fixture(scope="module")
def runtime_parts():
    torch.manual_seed(0)
    source = open_source("town", seed=0, cavs=4, frames=6)
    return source, Representation(TunnelVAE())


def _runtime(parts, policy, vehicle_id=1):
    source, representation = parts
    config = replace(AdaMapConfig(), fleet__policy=policy, fleet__cavs=4)
    return VehicleRuntime(vehicle_id, source=source, config=config, representation=representation, score=True)


@pytest.mark.parametrize("policy", ["adamap-lite", "vips"])
def test_reports_are_valid_and_timed(runtime_parts, policy):
    runtime = _runtime(runtime_parts, policy)
    local_map = LocalMap()
    for frame in range(3):
        report, diagnostic = runtime.step(frame, stamp_ns=frame * 100_000_000, local_map=local_map)
        scored = runtime.score_last()
        latents = [o for o in report.objects if o.shape_codec.startswith("vae")]
        if latents:
            assert scored["cd_m_mean"] > 0 and len(scored["cd_m"]) == len(latents)
        decoded = VehicleReport.decode(report.encode())
        assert decoded.vehicle_id == 1 and decoded.frame == frame and decoded.policy == policy
        t, parts = decoded.timings_ms, diagnostic["parts_ms"]
        assert set(t) == {"compute_ms"}  # stage times, counts and the localization used stay on board
        assert parts["compute_ms"] == pytest.approx(parts["localize_ms"] + parts["control_ms"] + parts["encode_ms"], rel=1e-9)
        assert t["compute_ms"] == math.ceil(parts["compute_ms"])  # whole milliseconds on the wire, rounded up
        assert diagnostic["objects_sent"] == len(decoded.objects) <= diagnostic["objects_detected"]
        codecs = {o.shape_codec for o in decoded.objects}
        assert codecs <= ({"vae-float16", "vae-int8"} if policy == "adamap-lite" else {"zstd-float32", "none"})
    truth = runtime_parts[0].truth(2)
    for obj in decoded.objects:  # descriptors are in the world frame, near a true vehicle
        assert np.min(np.linalg.norm(truth.centers[:, :2] - obj.center_m[:2], axis=1)) < 2.0


def _through_edge(runtime, edge, local_map, frame, stamp_ns):
    """One frame of a CAV's report straight to an edge (5 ms on the air): (payload, diagnostic,
    the edge's frame result)."""
    from adamap.schema import DeliveredReport

    report, diagnostic = runtime.step(frame, stamp_ns=stamp_ns, local_map=local_map)
    payload = report.encode()
    delivered = DeliveredReport(vehicle_id=runtime.vehicle_id, frame=frame, size_bytes=len(payload), delay_ms=5.0,
                                delay_parts_ms={"transmission_ms": 5.0}, sinr_db=10.0, rate_bps=1e6, lost=False, report=payload)
    return payload, diagnostic, edge.process_frame(frame=frame, stamp_ns=stamp_ns, delivered=[delivered])


def test_reuse_names_an_object_the_map_predicts_but_saw_too_long_ago_in_its_seen_list(runtime_parts):
    """Through a real edge: AdaMap-Reuse refreshes an object whose shape the map holds and which
    it predicts where the CAV sees it by its id in `seen` (no row) when `reuse_seen_position_m`
    turns that on, and the map takes it as seen."""
    from adamap.edge import EdgeRuntime
    from adamap.schema import unpack_seen
    from adamap.shapes import ShapeDecoder

    source, representation = runtime_parts
    config = replace(AdaMapConfig(), fleet__policy="adamap-reuse", fleet__cavs=4, mapping__reuse_min_points=1,
                     mapping__reuse_seen_position_m=0.25)
    runtime = VehicleRuntime(1, source=source, config=config, representation=representation)
    edge, local_map, named = EdgeRuntime(config, decoder=ShapeDecoder(representation)), LocalMap(), []
    for frame in range(6):
        stamp_ns = frame * 100_000_000
        payload, diagnostic, result = _through_edge(runtime, edge, local_map, frame, stamp_ns)
        ids = unpack_seen(VehicleReport.decode(payload).seen).tolist()
        assert diagnostic["objects_seen"] == len(ids)
        if ids:
            named.append(frame)
            rows = edge.map.table.rows_of(ids)
            assert (rows >= 0).all() and (edge.map.table.last_seen_ns[rows] == stamp_ns).all()
        for update in result.updates:
            local_map.apply(update)
    assert named  # the town's vehicles drive on track: some refreshes go by id alone


def test_reuse_sends_the_shape_of_an_object_the_map_holds_with_its_row_not_as_a_descriptor(runtime_parts):
    """Through a real edge: at the first frame AdaMap-Reuse sends descriptors (the map holds
    nothing); then an object the map holds whose shape it still lacks goes as a row with the
    shape (`row_shapes`), at the cheapest level, and the edge takes it without a refusal."""
    from adamap.edge import EdgeRuntime
    from adamap.schema import unpack_row_shapes
    from adamap.shapes import ShapeDecoder

    source, representation = runtime_parts
    config = replace(AdaMapConfig(), fleet__policy="adamap-reuse", fleet__cavs=4)
    runtime = VehicleRuntime(1, source=source, config=config, representation=representation)
    edge, local_map, sizes = EdgeRuntime(config, decoder=ShapeDecoder(representation)), LocalMap(), []
    for frame in range(3):
        stamp_ns = frame * 100_000_000
        payload, diagnostic, result = _through_edge(runtime, edge, local_map, frame, stamp_ns)
        decoded = VehicleReport.decode(payload)
        indices, codecs, rfs, _, shapes = unpack_row_shapes(decoded.row_shapes, rows=len(decoded.keep_alive or b"") // 14)
        if frame == 0:
            assert decoded.objects and decoded.row_shapes is None and all(o.shape for o in decoded.objects)
        else:
            assert len(indices) == diagnostic["objects_shaped_rows"] > 0 and not decoded.objects  # the untrained VAE's shapes never count as good
            assert set(codecs.tolist()) == {2} and set(rfs.tolist()) == {64} and all(len(shape) == 18 for shape in shapes)
        sizes.append((len(payload), len(decoded.objects) + len(indices)))
        assert result.records[0].shape_bytes == sum(len(o.shape) for o in decoded.objects) + sum(map(len, shapes))
        for update in result.updates:
            local_map.apply(update)
    assert edge.refusals.total == 0
    assert sizes[1][0] / sizes[1][1] < 0.7 * sizes[0][0] / sizes[0][1]  # bytes an object: a row and a shape, against a descriptor


def test_a_tracking_frames_report_goes_out_before_its_detector_runs(runtime_parts):
    now, later = _runtime(runtime_parts, "adamap-lite", vehicle_id=2), _runtime(runtime_parts, "adamap-lite", vehicle_id=2)
    tracking_frames = 0
    for frame in range(6):
        stamp_ns = frame * 100_000_000
        report, diagnostic = now.step(frame, stamp_ns=stamp_ns, local_map=LocalMap())
        deferred, partial = later.step(frame, stamp_ns=stamp_ns, local_map=LocalMap(), finish=False)
        assert [o.track_id for o in deferred.objects] == [o.track_id for o in report.objects]
        tracking = diagnostic["used_tracking"]
        completed = later.finish_frame()
        assert bool(completed) == tracking  # a detection frame's detector ran before its report
        if tracking:
            tracking_frames += 1
            assert partial["parts_ms"]["detect_ms"] == 0.0 and completed["detect_ms"] > 0
            assert completed["localize_cpu_ms"] > partial["parts_ms"]["localize_cpu_ms"]
            assert diagnostic["parts_ms"]["detect_ms"] > 0  # `finish` (the default) ran it inside the step
    assert tracking_frames > 0


def test_ego_pose_reads_back_t_l2g(runtime_parts):
    frame = runtime_parts[0].frame(1, 0)
    x, y, z, roll, pitch, yaw = ego_pose(frame)
    from adamap.geometry import world_from_lidar

    np.testing.assert_allclose(world_from_lidar(x, y, z, roll=roll, pitch=pitch, yaw=yaw), frame.world_from_lidar, atol=1e-9)


def test_matched_objects_take_the_shared_maps_box():
    local_map = LocalMap()
    local_map.apply(MapUpdate(frame=0, stamp_ns=0, kind="snapshot", cell_id=0, objects=[
        MapObject(object_id=7, center_m=np.array([10.0, 0.0, 0.8]), yaw_rad=0.3, size_m=np.array([4.6, 1.9, 1.5]),
                  velocity_mps=np.zeros(3), kalman_state=np.array([10.0, 0.0, 0.0, 0.0]), state="confirmed")],
        removed=[], vehicles=[VehicleState(vehicle_id=2, pose=np.zeros(6), frame=0, transmission_ms=1.0, edge_ms=1.0,
                                          size_bytes=100, rate_bps=1e6)]))

    class Seen:
        def __init__(self, center):
            self.center_m, self.size_m, self.yaw_rad = np.array(center), np.array([4.0, 1.7, 1.4]), 0.0

    boxes, occluders, ids = shared_boxes([Seen([10.3, 0.1, 0.8]), Seen([40.0, 5.0, 0.8])], local_map, stamp_ns=0, gate_m=2.5)
    assert list(ids) == [7, -1]
    np.testing.assert_allclose(boxes.sizes_m[0], [4.6, 1.9, 1.5])
    assert boxes.yaws_rad[0] == pytest.approx(0.3)
    np.testing.assert_allclose(boxes.sizes_m[1], [4.0, 1.7, 1.4])
    assert len(occluders) == 2  # the map object and the unmatched detection


def test_reuse_leaves_out_only_what_the_map_predicts_and_saw_lately():
    """`_map_agreement`: agrees when dead-reckoned within the thresholds and seen less than
    reuse_refresh_s ago; predicts within the `seen` list's thresholds (off by default)."""
    from adamap.vehicle import _map_agreement

    config = replace(AdaMapConfig(), mapping__reuse_seen_position_m=0.5, mapping__reuse_seen_speed_mps=1.0)
    seen_ns = 1_000_000_000
    local_map = LocalMap()
    objects = [MapObject(object_id=i, center_m=np.array([x, 0.0, 0.8]), yaw_rad=0.0, size_m=np.array([4.6, 1.9, 1.5]),
                         velocity_mps=np.array([10.0, 0.0, 0.0]), kalman_state=np.array([x, 0.0, 10.0, 0.0]),
                         last_seen_ns=seen_ns, state="confirmed") for i, x in enumerate([0.0, 20.0, 40.0, 60.0])]
    local_map.apply(MapUpdate(frame=0, stamp_ns=seen_ns, kind="snapshot", cell_id=0, objects=objects, removed=[], vehicles=[]))

    class Seen:
        def __init__(self, x, vx=10.0):
            self.center_m, self.velocity_mps = np.array([x, 0.1, 0.8]), np.array([vx, 0.0, 0.0])

    now_ns = seen_ns + 100_000_000  # 0.1 s later the map dead-reckons every object 1 m along x
    seen = [Seen(1.2), Seen(22.0), Seen(41.0, vx=13.0), Seen(-5.0)]
    ids = np.array([0, 1, 2, -1])
    agrees, predicts = _map_agreement(local_map, ids, seen, now_ns, config)
    assert agrees.tolist() == predicts.tolist() == [True, False, False, False]
    stale_ns = seen_ns + int(config.mapping.reuse_refresh_s * 1e9) + 1
    on_track = [Seen(x + 10.0 * (stale_ns - seen_ns) / 1e9) for x in (0.0, 20.0, 40.0, 60.0)]
    agrees, predicts = _map_agreement(local_map, ids, on_track, stale_ns, config)
    assert agrees.tolist() == [False] * 4 and predicts.tolist() == [True, True, True, False]  # where the map says, seen too long ago
    assert _map_agreement(local_map, ids, on_track, stale_ns - 2, config)[0].tolist() == [True, True, True, False]
    assert not _map_agreement(local_map, ids, on_track, stale_ns, AdaMapConfig())[1].any()  # no seen lists by default


def test_of_several_cavs_only_the_objects_lead_refreshes_it_and_the_others_a_frame_later():
    """`_map_agreement`: the lowest-id CAV among the object's last viewers refreshes it after
    reuse_refresh_s; any other waits reuse_backup_s more (where the map lists no viewers, every
    CAV is a lead)."""
    from adamap.vehicle import _map_agreement

    config = AdaMapConfig()
    seen_ns = 1_000_000_000
    local_map = LocalMap()
    objects = [MapObject(object_id=i, center_m=np.array([x, 0.0, 0.8]), yaw_rad=0.0, size_m=np.array([4.6, 1.9, 1.5]),
                         velocity_mps=np.array([10.0, 0.0, 0.0]), kalman_state=np.array([x, 0.0, 10.0, 0.0]),
                         last_seen_ns=seen_ns, state="confirmed", viewers=viewers)
               for i, (x, viewers) in enumerate([(0.0, [7, 3]), (20.0, None)])]
    local_map.apply(MapUpdate(frame=0, stamp_ns=seen_ns, kind="snapshot", cell_id=0, objects=objects, removed=[], vehicles=[]))

    class Seen:
        def __init__(self, x):
            self.center_m, self.velocity_mps = np.array([x, 0.1, 0.8]), np.array([10.0, 0.0, 0.0])

    def agrees(vehicle_id, age_s):
        now_ns = seen_ns + int(round(age_s * 1e9))
        on_track = [Seen(x + 10.0 * age_s) for x in (0.0, 20.0)]
        return _map_agreement(local_map, np.array([0, 1]), on_track, now_ns, config, vehicle_id=vehicle_id)[0].tolist()

    refresh_s, backup_s = config.mapping.reuse_refresh_s, config.mapping.reuse_backup_s
    assert agrees(3, refresh_s - 0.01) == agrees(7, refresh_s - 0.01) == [True, True]
    assert agrees(3, refresh_s + 0.01) == [False, False]  # the lead refreshes; no viewers: every CAV does
    assert agrees(7, refresh_s + 0.01) == [True, False]  # another viewer leaves it to the lead
    assert agrees(9, refresh_s + backup_s - 0.01) == [True, False]  # so does a CAV the map did not list
    assert agrees(7, refresh_s + backup_s + 0.01) == [False, False]  # a frame later it takes over


def test_before_any_measured_rate_a_cav_starts_from_the_median_link_at_its_position(runtime_parts):
    """The rate prior is the channel model's median link where the CAV is, not a constant."""
    import math

    from adamap.channel.model import ChannelModel

    source, _ = runtime_parts
    runtime = _runtime(runtime_parts, "adamap")
    runtime.step(0, stamp_ns=0, local_map=LocalMap())
    position = source.frame(1, 0).world_from_lidar[:2, 3]
    expected_bps, _ = ChannelModel(runtime.config.channel).link_estimate(1, position)
    assert runtime.rates.observations == 0
    assert runtime.rates.log_rate()[0] == pytest.approx(math.log(expected_bps))
    assert abs(math.log(expected_bps / runtime.config.control.rate_prior_bps)) > 0.05  # a different start than the constant
    constant = VehicleRuntime(1, source=source, config=replace(runtime.config, control__rate_prior_from_link=False),
                              representation=runtime.representation)
    constant.step(0, stamp_ns=0, local_map=LocalMap())
    assert constant.rates.log_rate()[0] == pytest.approx(math.log(runtime.config.control.rate_prior_bps))


def test_reuse_keeps_a_small_shape_unless_the_view_shows_a_new_side():
    """`_good_shapes`: a shape under `reuse_min_points` is reused for a view of the sides it has,
    not for one of a side it lacks; one with `reuse_min_points` always; a predicted frame adds nothing."""
    from adamap.mapping.synthetic import box_surface_cloud
    from adamap.representation.frames import from_box_frame
    from adamap.vehicle import _good_shapes

    config = AdaMapConfig()
    rng = np.random.default_rng(4)
    size = np.array([4.5, 1.8, 1.5])
    front = box_surface_cloud(rng, viewpoint_box=np.array([4.0, 0.0, 0.0]), points=300).astype(np.float16)
    seen_ns = 1_000_000_000
    objects = [MapObject(object_id=i, center_m=np.array([10.0 * i, 0.0, 0.8]), yaw_rad=0.0, size_m=size,
                         shape_points=front, shape_quality=quality, shape_stamp_ns=seen_ns)
               for i, quality in enumerate([200, 200, 200, config.mapping.reuse_min_points])]
    local_map = LocalMap()
    local_map.apply(MapUpdate(frame=0, stamp_ns=seen_ns, kind="snapshot", cell_id=0, objects=objects, removed=[], vehicles=[]))

    class Track:
        def __init__(self, x, side):
            self.center_m, self.size_m, self.yaw_rad = np.array([x, 0.0, 0.8]), size, 0.0
            self._world = np.zeros((0, 3)) if side is None else from_box_frame(
                box_surface_cloud(rng, viewpoint_box=np.array([4.0 * side, 0.0, 0.0]), points=200),
                center=self.center_m, size=size, yaw=0.0)
            self.point_indices = np.arange(len(self._world))

        def points_in_world(self, frame):
            return self._world

    tracks = [Track(0.0, +1), Track(10.0, -1), Track(20.0, None), Track(30.0, -1), Track(40.0, +1)]
    ids = np.array([0, 1, 2, 3, -1])
    now_ns = seen_ns + 100_000_000
    assert _good_shapes(local_map, ids, tracks, None, now_ns, config).tolist() == [True, False, True, True, False]
    stale_ns = seen_ns + int(config.mapping.reuse_max_age_s * 1e9) + 1
    assert not _good_shapes(local_map, ids, tracks, None, stale_ns, config).any()


def _listing(vehicle_id: int, *, frame: int, pose) -> LocalMap:
    """A map that lists the CAV at `pose` as of `frame` (what the edge holds of it)."""
    local_map = LocalMap()
    local_map.apply(MapUpdate(frame=frame, stamp_ns=0, kind="snapshot", cell_id=0, objects=[], removed=[],
                              vehicles=[VehicleState(vehicle_id=vehicle_id, pose=np.asarray(pose, np.float64), frame=frame,
                                                     transmission_ms=1.0, edge_ms=1.0, size_bytes=100, rate_bps=1e6)]))
    return local_map


def test_a_report_leaves_out_the_ego_state_only_where_the_receivers_dead_reckon_it_within_tolerance(runtime_parts):
    from adamap.schema import EgoStates

    source = runtime_parts[0]
    fleet = AdaMapConfig().fleet
    unlisted, listed, misplaced = (_runtime(runtime_parts, "adamap-lite", vehicle_id=1) for _ in range(3))
    egos, left_out, held = EgoStates(), 0, np.zeros(6)  # the edge, and the pose it lists the CAV at
    for frame in range(source.num_frames):
        stamp_ns = frame * 100_000_000
        assert not unlisted.step(frame, stamp_ns=stamp_ns, local_map=LocalMap())[0].reckoned  # the map does not know it
        # a map that lists the CAV where it was not (the edge missed its pose) gets the pose again
        assert not misplaced.step(frame, stamp_ns=stamp_ns, local_map=_listing(1, frame=frame - 1, pose=held + 5.0))[0].reckoned
        report = VehicleReport.decode(listed.step(frame, stamp_ns=stamp_ns, local_map=_listing(1, frame=frame - 1, pose=held))[0].encode())
        truth = ego_pose(source.frame(1, frame))
        pose, velocity = egos.resolve(1, stamp_ns, report.ego_pose, report.ego_velocity_mps)
        assert np.linalg.norm(np.array(pose[:3]) - truth[:3]) <= fleet.ego_tolerance_m + 1e-4
        assert np.abs(np.angle(np.exp(1j * (np.array(pose[3:]) - truth[3:])))).max() <= fleet.ego_tolerance_rad + 1e-6
        left_out += report.reckoned
        held = np.array(pose)
    assert left_out >= source.num_frames // 2  # vehicle 1 of the town drives straight, speeding up gently
    strict = _runtime(runtime_parts, "adamap-lite", vehicle_id=1)
    strict.config = replace(strict.config, fleet__ego_refresh_s=0.0)
    truth = ego_pose(source.frame(1, 0))
    assert not any(strict.step(frame, stamp_ns=frame * 100_000_000, local_map=_listing(1, frame=0, pose=truth))[0].reckoned
                   for frame in range(3))


@pytest.mark.parametrize("on_rays", [True, False])
def test_the_edge_puts_decoded_shapes_on_the_rays_of_the_lidar_that_saw_them(runtime_parts, on_rays):
    """Through a real edge: with `snap_to_rays` every VAE-decoded point the map is given lies on a
    ray of the reporting CAV's LiDAR (at its ego pose, in the descriptor's box); without, the
    decoder's points do not."""
    from adamap.edge import EdgeRuntime
    from adamap.geometry import transform_points
    from adamap.representation.frames import from_box_frame
    from adamap.representation.scan import snap_to_rays
    from adamap.shapes import ShapeDecoder

    source, representation = runtime_parts
    config = replace(AdaMapConfig(), fleet__policy="adamap-lite", fleet__cavs=4, representation__snap_to_rays=on_rays)
    runtime = VehicleRuntime(1, source=source, config=config, representation=representation)
    edge, given = EdgeRuntime(config, decoder=ShapeDecoder(representation)), []
    ingest = edge.map.ingest_columns

    def capture(*, columns, decode_shapes, **kwargs):
        given.append((columns, decode_shapes(np.arange(len(columns)), None, 0)))
        return ingest(columns=columns, decode_shapes=decode_shapes, **kwargs)

    edge.map.ingest_columns = capture
    _through_edge(runtime, edge, LocalMap(), 0, 0)
    frame = source.frame(1, 0)
    lidar_from_world = np.linalg.inv(frame.world_from_lidar)
    off_ray = []
    for columns, clouds in given:
        for k, cloud in enumerate(clouds):
            assert cloud is not None
            world = from_box_frame(cloud, center=columns.center_m[k], size=columns.size_m[k], yaw=float(columns.yaw_rad[k]))
            in_lidar = transform_points(lidar_from_world, world)
            off_ray.append(np.linalg.norm(snap_to_rays(in_lidar, config.lidar) - in_lidar, axis=1).max())
    assert off_ray, "the CAV sent shapes"
    if on_rays:
        assert max(off_ray) < 1e-3  # the pose travels as float32
    else:
        assert min(off_ray) > 1e-2
