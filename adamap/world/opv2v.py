"""OPV2V-format data (CARLA-recorded cooperative perception): a reader and a writer.

Layout of a scenario folder: `<cav_id>/<6-digit timestamp>.pcd` (ASCII PCD, fields x y z rgb, in
the LiDAR frame, intensity in the red channel) and a `.yaml` beside each, 10 Hz. Poses are
`[x, y, z, roll, yaw, pitch]` in degrees in CARLA's left-handed world (y to the right); boxes are
`vehicles: {id: {location, center, extent (half sizes), angle [roll, yaw, pitch], speed (km/h)}}`
with the box centre at location + center.

adamap's world is right-handed (y to the left); the conversion mirrors y: (x, y, z) -> (x, -y, z),
yaw -> -yaw, pitch -> -pitch, roll unchanged, which maps CARLA's transform exactly onto the
paper's T_l2g. The writer adds keys other readers ignore: `adamap_ego` (the CAV's own box and
type), `type` per vehicle, and a `<timestamp>_hits.npy` beside each scan with the vehicle id each
point hit (-1 for none), so that a round trip gives back the same frames.
"""

from __future__ import annotations

import re
from collections import OrderedDict
from pathlib import Path

import numpy as np
import open3d as o3d
import yaml

from adamap.geometry import transform_points, world_from_lidar
from adamap.world.source import VEHICLE_TYPES, GroundTruthBoxes, SensorFrame

RATE_HZ = 10.0
"""OPV2V's frame rate."""


class _Loader(yaml.SafeLoader):
    """A safe YAML loader that also reads exponent floats without a dot (1e-05)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                 |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                 |\.[0-9_]+(?:[eE][-+][0-9]+)?
                 |[-+]?\.(?:inf|Inf|INF)
                 |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def read_yaml(path: Path) -> dict:
    """A metadata file of OPV2V."""
    with open(path) as handle:
        return yaml.load(handle, Loader=_Loader) or {}


# --- frames: CARLA (left-handed) <-> adamap (right-handed) ----------------------------------------
def pose_to_transform(pose: list[float]) -> np.ndarray:
    """The paper's T_l2g from an OPV2V pose [x, y, z, roll, yaw, pitch] (degrees, CARLA)."""
    x, y, z, roll, yaw, pitch = (float(v) for v in pose)
    return world_from_lidar(x, -y, z, roll=np.radians(roll), pitch=-np.radians(pitch), yaw=-np.radians(yaw))


def transform_to_pose(transform: np.ndarray) -> list[float]:
    """The OPV2V pose [x, y, z, roll, yaw, pitch] (degrees, CARLA) of a T_l2g."""
    r = transform[:3, :3]
    pitch = -np.arcsin(np.clip(r[2, 0], -1.0, 1.0))
    roll = np.arctan2(r[2, 1], r[2, 2])
    yaw = np.arctan2(r[1, 0], r[0, 0])
    x, y, z = transform[:3, 3]
    return [float(x), float(-y), float(z), float(np.degrees(roll)), float(-np.degrees(yaw)), float(-np.degrees(pitch))]


def _type_from_size(length_m: float, height_m: float) -> int:
    """A body type for a box without one (real OPV2V data)."""
    if length_m > 8.0:
        return VEHICLE_TYPES.index("bus")
    if length_m > 5.6 or height_m > 2.4:
        return VEHICLE_TYPES.index("truck")
    if height_m > 1.9:
        return VEHICLE_TYPES.index("van")
    return VEHICLE_TYPES.index("suv" if height_m > 1.6 else "sedan")


def _box_entry(center, size, yaw, speed_mps, type_code) -> dict:
    """An OPV2V vehicle entry: location at the bottom centre, center offset to the box centre."""
    x, y, z = (float(v) for v in center)
    half = [float(v) / 2 for v in size]
    return {
        "location": [x, -y, z - half[2]],
        "center": [0.0, 0.0, half[2]],
        "extent": half,
        "angle": [0.0, float(-np.degrees(yaw)), 0.0],
        "speed": float(speed_mps * 3.6),
        "type": VEHICLE_TYPES[int(type_code)],
    }


def _parse_box(entry: dict) -> tuple[np.ndarray, np.ndarray, float, float, int]:
    location = np.asarray(entry.get("location", [0, 0, 0]), float)
    offset = np.asarray(entry.get("center", [0, 0, 0]), float)
    carla_center = location + offset
    center = np.array([carla_center[0], -carla_center[1], carla_center[2]])
    size = 2 * np.asarray(entry["extent"], float)
    yaw = -np.radians(float(entry.get("angle", [0, 0, 0])[1]))
    speed = float(entry.get("speed", 0.0)) / 3.6
    name = entry.get("type")
    code = VEHICLE_TYPES.index(name) if name in VEHICLE_TYPES else _type_from_size(size[0], size[2])
    return center, size, yaw, speed, code


# --- point clouds ---------------------------------------------------------------------------------
def write_pcd(path: Path, points_in_lidar: np.ndarray) -> None:
    """(N, 4) x, y, z, intensity in adamap's LiDAR frame as an OPV2V ASCII PCD."""
    cloud = o3d.geometry.PointCloud()
    xyz = points_in_lidar[:, :3].astype(np.float64) * np.array([1.0, -1.0, 1.0])
    cloud.points = o3d.utility.Vector3dVector(xyz)
    intensity = np.clip(points_in_lidar[:, 3:4].astype(np.float64), 0.0, 1.0)
    cloud.colors = o3d.utility.Vector3dVector(np.repeat(intensity, 3, axis=1))
    o3d.io.write_point_cloud(str(path), cloud, write_ascii=True)


def read_pcd(path: Path) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity in adamap's LiDAR frame from an OPV2V PCD."""
    cloud = o3d.io.read_point_cloud(str(path))
    xyz = np.asarray(cloud.points) * np.array([1.0, -1.0, 1.0])
    colors = np.asarray(cloud.colors)
    intensity = colors[:, :1] if len(colors) == len(xyz) else np.zeros((len(xyz), 1))
    return np.hstack([xyz, intensity]).astype(np.float32)


# --- the reader -----------------------------------------------------------------------------------
def _scenario_folder(path: Path) -> Path:
    """`path` itself when it holds CAV folders, or its only scenario folder."""
    if not path.is_dir():
        raise ValueError(f"OPV2V folder {str(path)!r} does not exist: write opv2v:PATH with PATH a scenario folder")
    if _cav_folders(path):
        return path
    scenarios = sorted(p for p in path.iterdir() if p.is_dir() and _cav_folders(p))
    if len(scenarios) == 1:
        return scenarios[0]
    if not scenarios:
        raise ValueError(f"{str(path)!r} holds no OPV2V scenario (folders of <cav_id>/<timestamp>.yaml)")
    names = ", ".join(p.name for p in scenarios[:5])
    raise ValueError(f"{str(path)!r} holds {len(scenarios)} scenarios ({names}, ...): name one of them")


def _cav_folders(path: Path) -> list[Path]:
    return sorted((p for p in path.iterdir() if p.is_dir() and p.name.lstrip("-").isdigit()
                   and any(p.glob("*.yaml"))), key=lambda p: int(p.name))


class Opv2vSource:
    """A folder of OPV2V data as a `SensorSource`.

    `path`: a scenario folder (or a folder holding exactly one). `cavs`: how many CAVs (the first
    by id) or which ids; `frames`: serve only the first frames.
    """

    def __init__(self, path: str | Path, *, cavs=None, frames=None, cache: int = 4):
        self.path = _scenario_folder(Path(path))
        folders = {int(p.name): p for p in _cav_folders(self.path)}
        stamps = sorted({int(f.stem) for p in folders.values() for f in p.glob("*.yaml") if f.stem.isdigit()})
        if not stamps:
            raise ValueError(f"{str(self.path)!r} holds no <timestamp>.yaml files")
        self._folders = folders
        self._stamps = stamps[: frames] if frames is not None else stamps
        if frames is not None and frames < 1:
            raise ValueError(f"frames must be at least 1, got {frames}")
        all_ids = sorted(folders)
        if cavs is None:
            self._cav_ids = all_ids
        elif isinstance(cavs, (int, np.integer)):
            if not 0 <= cavs <= len(all_ids):
                raise ValueError(f"cavs must be between 0 and {len(all_ids)} (the CAVs of {self.path}), got {cavs}")
            self._cav_ids = all_ids[: int(cavs)]
        else:
            unknown = sorted(set(cavs) - set(all_ids))
            if unknown:
                raise ValueError(f"CAVs {unknown} are not in {self.path} (it has {all_ids})")
            self._cav_ids = [int(v) for v in cavs]
        self._meta: OrderedDict[tuple[int, int], dict] = OrderedDict()
        self._truths: OrderedDict[int, GroundTruthBoxes] = OrderedDict()
        self._cache = cache

    @property
    def cav_ids(self) -> list[int]:
        return list(self._cav_ids)

    @property
    def num_frames(self) -> int:
        return len(self._stamps)

    @property
    def rate_hz(self) -> float:
        return RATE_HZ

    def _file(self, vehicle_id: int, index: int, suffix: str) -> Path:
        if not 0 <= index < len(self._stamps):
            raise IndexError(f"frame {index} is outside 0..{len(self._stamps) - 1}")
        return self._folders[vehicle_id] / f"{self._stamps[index]:06d}{suffix}"

    def metadata(self, vehicle_id: int, index: int) -> dict:
        """The yaml of CAV `vehicle_id` at frame `index` (cached)."""
        key = (vehicle_id, index)
        if key not in self._meta:
            path = self._file(vehicle_id, index, ".yaml")
            if not path.exists():
                raise KeyError(f"CAV {vehicle_id} has no frame {index} ({path.name})")
            self._meta[key] = read_yaml(path)
            while len(self._meta) > self._cache * max(len(self._folders), 1):
                self._meta.popitem(last=False)
        return self._meta[key]

    def truth(self, index: int) -> GroundTruthBoxes:
        """Every vehicle listed by any CAV at frame `index`, and the CAVs themselves."""
        if index in self._truths:
            return self._truths[index]
        boxes: dict[int, tuple] = {}
        for vehicle_id in sorted(self._folders):
            if not self._file(vehicle_id, index, ".yaml").exists():
                continue
            meta = self.metadata(vehicle_id, index)
            for other, entry in (meta.get("vehicles") or {}).items():
                boxes.setdefault(int(other), _parse_box(entry))
            if "adamap_ego" in meta:
                boxes.setdefault(vehicle_id, _parse_box(meta["adamap_ego"]))
        ids = sorted(boxes)
        parsed = [boxes[v] for v in ids]
        truth = GroundTruthBoxes(
            vehicle_ids=np.array(ids, np.int64),
            centers=np.array([p[0] for p in parsed], float).reshape(-1, 3),
            sizes=np.array([p[1] for p in parsed], float).reshape(-1, 3),
            yaws=np.array([p[2] for p in parsed], float),
            velocities=np.array([[p[3] * np.cos(p[2]), p[3] * np.sin(p[2]), 0.0] for p in parsed], float).reshape(-1, 3),
            type_codes=np.array([p[4] for p in parsed], np.int64),
        )
        self._truths[index] = truth
        while len(self._truths) > self._cache:
            self._truths.popitem(last=False)
        return truth

    def frame(self, vehicle_id: int, index: int) -> SensorFrame:
        if vehicle_id not in self._cav_ids:
            raise KeyError(f"vehicle {vehicle_id} is not a CAV of this source")
        meta = self.metadata(vehicle_id, index)
        transform = pose_to_transform(meta["lidar_pose"])
        points = read_pcd(self._file(vehicle_id, index, ".pcd"))
        truth = self.truth(index)
        hits_path = self._file(vehicle_id, index, "_hits.npy")
        if hits_path.exists():
            hit_vehicle = np.load(hits_path).astype(np.int64)
        else:
            hit_vehicle = points_in_boxes(points[:, :3], truth, transform, skip=vehicle_id)
        ego_pose = meta.get("true_ego_pos", meta["lidar_pose"])
        yaw = -np.radians(float(ego_pose[4]))
        speed = float(meta.get("ego_speed", 0.0)) / 3.6
        return SensorFrame(
            vehicle_id=vehicle_id,
            frame=index,
            stamp_ns=int(round(index * 1e9 / RATE_HZ)),
            points_in_lidar=points,
            world_from_lidar=transform,
            ego_velocity=np.array([speed * np.cos(yaw), speed * np.sin(yaw), 0.0]),
            truth=truth,
            hit_vehicle=hit_vehicle,
        )


def points_in_boxes(points_in_lidar: np.ndarray, truth: GroundTruthBoxes, world_from_lidar: np.ndarray,
                    *, skip: int, margin_m: float = 0.1, above_ground_m: float = 0.15) -> np.ndarray:
    """(N,) id of the box each LiDAR-frame point lies in (-1 for none), ignoring the bottom `above_ground_m`."""
    labels = np.full(len(points_in_lidar), -1, np.int64)
    world = transform_points(world_from_lidar, points_in_lidar)
    for k, vehicle_id in enumerate(truth.vehicle_ids):
        if vehicle_id == skip:
            continue
        d = world - truth.centers[k]
        half = truth.sizes[k] / 2
        if np.min(np.linalg.norm(d[:, :2], axis=1), initial=np.inf) > np.linalg.norm(half[:2]) + margin_m:
            continue
        c, s = np.cos(truth.yaws[k]), np.sin(truth.yaws[k])
        along, across = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
        inside = (np.abs(along) <= half[0] + margin_m) & (np.abs(across) <= half[1] + margin_m)
        inside &= (d[:, 2] <= half[2] + margin_m) & (d[:, 2] >= -half[2] + above_ground_m)
        labels[inside] = vehicle_id
    return labels


# --- the writer -----------------------------------------------------------------------------------
def _selection(values: list[int], choice, what: str) -> list[int]:
    if choice is None:
        return list(values)
    if isinstance(choice, (int, np.integer)):
        if not 0 < choice <= len(values):
            raise ValueError(f"{what} must be between 1 and {len(values)}, got {choice}")
        return list(values[: int(choice)])
    unknown = sorted(set(choice) - set(values))
    if unknown:
        raise ValueError(f"{what} {unknown} are not in the source")
    return [int(v) for v in choice]


def export_opv2v(source, out_dir: str | Path, *, frames=None, cavs=None) -> Path:
    """Write `source` as one OPV2V scenario folder `out_dir`; `frames` (first N or indices) and
    `cavs` (first N or ids) choose what. Returns the folder."""
    out = Path(out_dir)
    frame_ids = _selection(list(range(source.num_frames)), frames, "frames")
    cav_ids = _selection(source.cav_ids, cavs, "cavs")
    out.mkdir(parents=True, exist_ok=True)
    (out / "data_protocol.yaml").write_text(yaml.safe_dump({
        "adamap": {"rate_hz": float(source.rate_hz), "cavs": cav_ids, "frames": len(frame_ids)},
    }))
    for vehicle_id in cav_ids:
        folder = out / str(vehicle_id)
        folder.mkdir(exist_ok=True)
        for stamp, index in enumerate(frame_ids):
            frame = source.frame(vehicle_id, index)
            _write_frame(folder, stamp, frame)
    return out


def _write_frame(folder: Path, stamp: int, frame: SensorFrame) -> None:
    truth = frame.truth
    speeds = np.linalg.norm(truth.velocities[:, :2], axis=1)
    entries = {
        int(v): _box_entry(truth.centers[k], truth.sizes[k], truth.yaws[k], speeds[k], truth.type_codes[k])
        for k, v in enumerate(truth.vehicle_ids)
    }
    ego = entries.pop(frame.vehicle_id)
    lidar_pose = transform_to_pose(frame.world_from_lidar)
    ego_pose = [ego["location"][0], ego["location"][1], ego["location"][2]] + lidar_pose[3:]
    meta = {
        "lidar_pose": lidar_pose,
        "true_ego_pos": ego_pose,
        "predicted_ego_pos": ego_pose,
        "ego_speed": float(np.linalg.norm(frame.ego_velocity[:2]) * 3.6),
        "vehicles": entries,
        "adamap_ego": ego,
    }
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    (folder / f"{stamp:06d}.yaml").write_text(yaml.dump(meta, Dumper=dumper, default_flow_style=None))
    write_pcd(folder / f"{stamp:06d}.pcd", frame.points_in_lidar)
    np.save(folder / f"{stamp:06d}_hits.npy", frame.hit_vehicle.astype(np.int32))
