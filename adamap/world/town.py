"""The built-in synthetic town as a `SensorSource`: layout, traffic, meshes and LiDAR together.

Traffic is simulated from frame 0 on first use and cached for all vehicles (cheap); each scan is
cast on demand. Over flat ground the static objects form one ray-casting scene built once, and
each frame adds a scene of its posed vehicles (shared by every CAV of the frame). Everything
follows from the seed, so any process serves identical frames.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from adamap.config import LidarConfig, TownConfig
from adamap.geometry import world_from_lidar
from adamap.world.lanes import LaneGraph, build_lane_graph
from adamap.world.layout import Layout, build_layout
from adamap.world.lidar import (
    FrameScene,
    Obstacles,
    OwnHits,
    SplitScene,
    build_scene,
    build_split_scene,
    build_static_scene,
    cast_level_scan,
    cast_scan,
    is_level,
    own_body_hits,
    own_body_rays,
    ray_pattern,
    retain_freed_memory,
)
from adamap.world.meshes import vehicle_mesh, visible_surface
from adamap.world.scenery import (
    KINDS,
    StaticBoxes,
    TownBackground,
    build_scenery,
    first_triangles,
    ground_mesh,
    scenery_mesh,
)
from adamap.world.source import GroundTruthBoxes, SensorFrame
from adamap.world.traffic import TrafficHistory, TrafficSim


@dataclass
class VehiclePoses:
    """Every vehicle at one frame: `bases` (N, 3) ground point under the box centre,
    `rotations` (N, 3, 3) body-to-world, `rolls`, `pitches`, `yaws`, `speeds` (N,)."""

    bases: np.ndarray
    rotations: np.ndarray
    rolls: np.ndarray
    pitches: np.ndarray
    yaws: np.ndarray
    speeds: np.ndarray


def _rotations(rolls, pitches, yaws) -> np.ndarray:
    """(N, 3, 3) Rz(yaw) Ry(pitch) Rx(roll), the rotation of the paper's T_l2g."""
    cr, sr, cp, sp, cy, sy = np.cos(rolls), np.sin(rolls), np.cos(pitches), np.sin(pitches), np.cos(yaws), np.sin(yaws)
    return np.stack([
        np.stack([cp * cy, -cr * sy + cy * sp * sr, cr * cy * sp + sr * sy], -1),
        np.stack([cp * sy, cr * cy + sp * sr * sy, cr * sp * sy - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1),
    ], -2)


class TownSource:
    """The synthetic town: `frame(vehicle_id, index)` casts that CAV's scan on demand.

    `cavs`: how many driving vehicles are connected (the first ids), or the list of their ids;
    None takes `town.num_cavs` (at most all driving vehicles). `frames`: frames served; None takes `town.num_frames`.
    """

    def __init__(self, town: TownConfig | None = None, lidar: LidarConfig | None = None, *,
                 cavs: int | list[int] | None = None, frames: int | None = None, scene_cache: int = 2):
        self.town = town or TownConfig()
        self.lidar = lidar or LidarConfig()
        if self.lidar.retain_freed_memory:
            retain_freed_memory()
        self._num_frames = int(self.town.num_frames if frames is None else frames)
        if self._num_frames < 1:
            raise ValueError(f"frames must be at least 1, got {self._num_frames}")
        self.layout: Layout = build_layout(self.town)
        self.graph: LaneGraph = build_lane_graph(self.layout)
        self.scenery: StaticBoxes = build_scenery(self.layout, seed=self.town.seed)
        self.history = TrafficHistory(TrafficSim(
            layout=self.layout, graph=self.graph, num_vehicles=self.town.num_vehicles,
            num_parked=self.town.num_parked, seed=self.town.seed, dt_s=1.0 / self.town.rate_hz,
        ))
        self.specs = self.history.specs
        self._vehicle_ids = [spec.vehicle_id for spec in self.specs]
        self._row_of = {vehicle_id: k for k, vehicle_id in enumerate(self._vehicle_ids)}
        self._cav_ids = self._choose_cavs(cavs)
        self._static_mesh = scenery_mesh(self.layout, self.scenery)
        self._templates = [vehicle_mesh(spec) for spec in self.specs]
        self.pattern = ray_pattern(self.lidar)
        self._own_rays: dict[int, np.ndarray] = {}
        self._own_hits: dict[int, OwnHits] = {}
        lows, highs = self.scenery.lows, self.scenery.highs
        self._static_footprints = np.stack([
            np.stack([lows[:, 0], lows[:, 1]], 1), np.stack([highs[:, 0], lows[:, 1]], 1),
            np.stack([highs[:, 0], highs[:, 1]], 1), np.stack([lows[:, 0], highs[:, 1]], 1),
        ], axis=1)
        self._buildings = np.flatnonzero(self.scenery.kinds == KINDS.index("building"))
        self._building_triangles = first_triangles(self.layout, self.scenery)[self._buildings]
        self.fast_cast = True
        self._scenes: OrderedDict[int, FrameScene] = OrderedDict()
        self._split_scenes: OrderedDict[int, SplitScene] = OrderedDict()
        self._scene_cache = scene_cache
        self._flat = max(self.layout.ground.amplitudes_m) == 0.0
        self._static_scene = build_static_scene(
            self._static_mesh, first_triangle=len(ground_mesh(self.layout)[1])) if self._flat else None
        self._obstacles: OrderedDict[int, Obstacles] = OrderedDict()
        self._background = TownBackground(self.layout, self.scenery)
        self._poses: dict[int, VehiclePoses] = {}
        self._sizes = np.array([spec.size for spec in self.specs])
        self._surfaces: dict[tuple[int, int], np.ndarray] = {}

    def _choose_cavs(self, cavs) -> list[int]:
        driving = [spec.vehicle_id for spec in self.specs[: self.town.num_vehicles]]
        if cavs is None:  # the config's share, at most every driving vehicle
            cavs = min(self.town.num_cavs, len(driving))
        if isinstance(cavs, (int, np.integer)):
            if not 0 <= cavs <= len(driving):
                raise ValueError(f"cavs must be between 0 and {len(driving)} (the driving vehicles), got {cavs}")
            return driving[: int(cavs)]
        unknown = sorted(set(cavs) - set(driving))
        if unknown:
            raise ValueError(f"vehicles {unknown} are not driving vehicles of this town (0..{len(driving) - 1})")
        return [int(v) for v in cavs]

    # --- the SensorSource interface ------------------------------------------------------------
    @property
    def cav_ids(self) -> list[int]:
        return list(self._cav_ids)

    @property
    def num_frames(self) -> int:
        return self._num_frames

    @property
    def rate_hz(self) -> float:
        return float(self.town.rate_hz)

    def surface_box_frame(self, vehicle_id: int, *, points: int = 8192) -> np.ndarray:
        """(N, 3) the outer surface of vehicle `vehicle_id` in its box frame (unit half-sizes): of
        `points` points sampled on its mesh, the ones a LiDAR could see, about half
        (`meshes.visible_surface`, seeded by the vehicle id; cached). The true shape that map
        shapes are scored against."""
        cached = self._surfaces.get((vehicle_id, points))
        if cached is None:
            spec = self.specs[self._row_of[vehicle_id]]
            body = visible_surface(self._templates[self._row_of[vehicle_id]], points=points,
                                   rng=np.random.default_rng(vehicle_id))
            half = np.array([spec.length_m, spec.width_m, spec.height_m]) / 2
            cached = self._surfaces[(vehicle_id, points)] = (body - [0.0, 0.0, half[2]]) / half
        return cached

    @property
    def vehicle_ids(self) -> list[int]:
        """Every vehicle of the town (driving, then parked)."""
        return list(self._vehicle_ids)

    def _check_index(self, index: int) -> None:
        if not 0 <= index < self._num_frames:
            raise IndexError(f"frame {index} is outside 0..{self._num_frames - 1}")

    def poses(self, index: int) -> VehiclePoses:
        """Every vehicle's pose at frame `index`, on the (possibly sloped) ground (the last few cached)."""
        self._check_index(index)
        cached = self._poses.get(index)
        if cached is None:
            cached = self._poses[index] = self._compute_poses(index)
            while len(self._poses) > 4:
                self._poses.pop(next(iter(self._poses)))
        return cached

    def _compute_poses(self, index: int) -> VehiclePoses:
        centers, yaws, speeds = self.history.at(index)
        ground = self.layout.ground
        gradient = ground.gradient(centers)
        forward = gradient[:, 0] * np.cos(yaws) + gradient[:, 1] * np.sin(yaws)
        left = -gradient[:, 0] * np.sin(yaws) + gradient[:, 1] * np.cos(yaws)
        pitches, rolls = -np.arctan(forward), np.arctan(left)
        bases = np.concatenate([centers, ground.height(centers)[:, None]], axis=1)
        return VehiclePoses(bases, _rotations(rolls, pitches, yaws), rolls, pitches, yaws.copy(), speeds.copy())

    def truth(self, index: int) -> GroundTruthBoxes:
        poses = self.poses(index)
        sizes = self._sizes.copy()
        up = poses.rotations[:, :, 2]
        centers = poses.bases + up * (sizes[:, 2:3] / 2)
        forward = poses.rotations[:, :, 0]
        return GroundTruthBoxes(
            vehicle_ids=np.array(self.vehicle_ids, np.int64),
            centers=centers,
            sizes=sizes,
            yaws=poses.yaws,
            velocities=forward * poses.speeds[:, None],
            type_codes=np.array([spec.type_code for spec in self.specs], np.int64),
        )

    def world_from_lidar(self, vehicle_id: int, index: int) -> np.ndarray:
        """The paper's T_l2g of the LiDAR on vehicle `vehicle_id` at frame `index`."""
        poses = self.poses(index)
        k = self._row_of[vehicle_id]
        spec = self.specs[k]
        origin = poses.bases[k] + poses.rotations[k, :, 2] * (spec.height_m + self.lidar.mount_above_roof_m)
        return world_from_lidar(*origin, roll=poses.rolls[k], pitch=poses.pitches[k], yaw=poses.yaws[k])

    def frame(self, vehicle_id: int, index: int) -> SensorFrame:
        """The scan of CAV `vehicle_id` at frame `index`; `ego_velocity` is in the world frame, m/s."""
        if vehicle_id not in self._cav_ids:
            raise KeyError(f"vehicle {vehicle_id} is not a CAV of this source")
        self._check_index(index)
        transform = self.world_from_lidar(vehicle_id, index)
        rng = np.random.default_rng([self.town.seed, 606, vehicle_id, index])
        scan = self.cast(vehicle_id, index, rng=rng)
        truth = self.truth(index)
        k = truth.index_of(vehicle_id)
        return SensorFrame(
            vehicle_id=vehicle_id,
            frame=index,
            stamp_ns=int(round(index * 1e9 / self.rate_hz)),
            points_in_lidar=scan.points_in_lidar,
            world_from_lidar=transform,
            ego_velocity=truth.velocities[k].copy(),
            truth=truth,
            hit_vehicle=scan.hit_vehicle,
        )

    def background(self) -> TownBackground:
        """The HD map of ground and static scenery."""
        return self._background

    def cast(self, vehicle_id: int, index: int, *, rng: np.random.Generator, nthreads: int = 1):
        """The LiDAR scan (a `lidar.Scan`) of `vehicle_id` at frame `index`.

        With `fast_cast` off every ray is cast against one scene of everything (the reference
        the fast paths are tested against)."""
        transform = self.world_from_lidar(vehicle_id, index)
        common = dict(world_from_lidar=transform, pattern=self.pattern, config=self.lidar, own_vehicle_id=vehicle_id,
                      rng=rng, nthreads=nthreads)
        if not self.fast_cast:
            return cast_scan(self.scene(index), **common)
        fast = dict(ground=self.layout.ground, obstacles=self.obstacles(index), own_rays=self.own_rays(vehicle_id))
        if self._flat and is_level(transform, self.layout.ground):
            return cast_level_scan(self.split_scene(index), **common, **fast, own_hits=self.own_hits(vehicle_id))
        return cast_scan(self.scene(index), **common, **fast)

    def own_rays(self, vehicle_id: int) -> np.ndarray:
        """(R,) rays of this vehicle's LiDAR that pass through its own body (cached)."""
        if vehicle_id not in self._own_rays:
            spec = self.specs[self._row_of[vehicle_id]]
            self._own_rays[vehicle_id] = own_body_rays(
                self.pattern, length_m=spec.length_m, width_m=spec.width_m, mount_m=self.lidar.mount_above_roof_m)
        return self._own_rays[vehicle_id]

    def prepare_cav(self, vehicle_id: int) -> bool:
        """Compute now what every scan of CAV `vehicle_id` reuses (the rays through its own body
        and where they meet it); False when done already."""
        if vehicle_id in self._own_hits:
            return False
        self.own_hits(vehicle_id)
        return True

    def own_hits(self, vehicle_id: int) -> OwnHits:
        """The rays of this vehicle's LiDAR that meet its own body, and where (cached)."""
        if vehicle_id not in self._own_hits:
            k = self._row_of[vehicle_id]
            self._own_hits[vehicle_id] = own_body_hits(
                self.pattern, self._templates[k], own_rays=self.own_rays(vehicle_id),
                sensor_height_m=self.specs[k].height_m + self.lidar.mount_above_roof_m)
        return self._own_hits[vehicle_id]

    def obstacles(self, index: int) -> Obstacles:
        """Footprints and heights of every vehicle (at frame `index`) and every static object (the last few cached)."""
        if index in self._obstacles:
            return self._obstacles[index]
        built = self._obstacles[index] = self._compute_obstacles(index)
        while len(self._obstacles) > 4:
            self._obstacles.popitem(last=False)
        return built

    def _compute_obstacles(self, index: int) -> Obstacles:
        poses = self.poses(index)
        sizes = self._sizes
        half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], float)
        local = half[None] * sizes[:, None, :2] / 2
        rot = poses.rotations[:, :2, :2]
        vehicles = np.einsum("nij,nkj->nki", rot, local) + poses.bases[:, None, :2]
        # the z of the box corners: the footprint corners at the bottom and at the roof
        corner_z = np.einsum("nj,nkj->nk", poses.rotations[:, 2, :2], local)
        lift = poses.rotations[:, 2, 2] * sizes[:, 2]
        bottoms = poses.bases[:, 2] + np.minimum(corner_z.min(1), (corner_z + lift[:, None]).min(1))
        tops = poses.bases[:, 2] + np.maximum(corner_z.max(1), (corner_z + lift[:, None]).max(1))
        return Obstacles(
            footprints=np.concatenate([vehicles, self._static_footprints]),
            owners=np.concatenate([np.array(self.vehicle_ids, np.int64), np.full(len(self._static_footprints), -1)]),
            bottoms=np.concatenate([bottoms, self.scenery.lows[:, 2]]),
            tops=np.concatenate([tops, self.scenery.highs[:, 2]]),
            building_rows=len(vehicles) + self._buildings,
            building_lows=self.scenery.lows[self._buildings],
            building_highs=self.scenery.highs[self._buildings],
            building_triangles=self._building_triangles,
        )

    # --- scenes --------------------------------------------------------------------------------
    def vehicle_mesh_at(self, index: int):
        """All vehicles posed at frame `index` as one mesh, and the vehicle id of each triangle."""
        poses = self.poses(index)
        vertices, triangles, reflect, vertex_owner, triangle_owner = self._stacked_templates()
        posed = np.einsum("vij,vj->vi", poses.rotations[vertex_owner], vertices) + poses.bases[vertex_owner]
        return (posed, triangles, reflect), triangle_owner

    def _stacked_templates(self):
        """Every vehicle's body-frame mesh in one array, with the vehicle (index, id) of each vertex/triangle."""
        if getattr(self, "_stacked", None) is None:
            vertices, triangles, reflect, vertex_owner, triangle_owner, base = [], [], [], [], [], 0
            for k, (v, t, r) in enumerate(self._templates):
                vertices.append(v)
                triangles.append(t + base)
                reflect.append(r)
                vertex_owner.append(np.full(len(v), k))
                triangle_owner.append(np.full(len(t), self.specs[k].vehicle_id, np.int64))
                base += len(v)
            self._stacked = tuple(np.concatenate(a) for a in (vertices, triangles, reflect, vertex_owner, triangle_owner))
        return self._stacked

    def prepare_frame(self, index: int) -> bool:
        """Build (now, not on the first cast) the scene the fast scans of frame `index` cast
        against; False when it was built already."""
        cache = self._split_scenes if self._flat else self._scenes
        if index in cache:
            return False
        if self._flat:
            self.split_scene(index)
        else:
            self.scene(index).scene.cast_rays(o3d.core.Tensor(np.zeros((1, 6), np.float32)), nthreads=1)
        return True

    def split_scene(self, index: int) -> SplitScene:
        """The static scene and frame `index`'s vehicle scene, over flat ground (the last few are cached)."""
        if not self._flat:
            raise ValueError("the split scene serves flat ground only")
        if index in self._split_scenes:
            self._split_scenes.move_to_end(index)
            return self._split_scenes[index]
        mesh, owners = self.vehicle_mesh_at(index)
        built = build_split_scene(self._static_scene, self._static_mesh[2], mesh, owners)
        self._split_scenes[index] = built
        while len(self._split_scenes) > self._scene_cache:
            self._split_scenes.popitem(last=False)
        return built

    def scene(self, index: int) -> FrameScene:
        """The ray-casting scene of frame `index`, everything in one (the last few are cached)."""
        if index in self._scenes:
            self._scenes.move_to_end(index)
            return self._scenes[index]
        mesh, owners = self.vehicle_mesh_at(index)
        built = build_scene(self._static_mesh, mesh, owners)
        self._scenes[index] = built
        while len(self._scenes) > self._scene_cache:
            self._scenes.popitem(last=False)
        return built


