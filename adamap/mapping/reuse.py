"""AdaMap-Reuse: skip the latent of an object whose fused shape the edge already holds.

The map tells vehicles, per object, its shape (`shape_points`), the fused point count
(`shape_quality`) and when it last grew (`shape_stamp_ns`). A vehicle matches its tracks to the
local map and, for a track whose object has a fresh shape that is good (`reuse_mask`) or that
its own view would add no new side to (`view_novelty`), sends only the box and kinematics
(codec "none", no latent): each object's cloud goes up about once, and again for a new side.
The policy also leaves out entirely an object the map already predicts where the CAV sees it
(`adamap.vehicle._map_agrees`); these helpers count the latent savings only.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from adamap.config import MappingConfig
from adamap.mapping.local_map import LocalMap
from adamap.schema import ObjectDescriptor, VehicleReport


def reuse_mask(local_map: LocalMap, centers_m: np.ndarray, now_ns: int, config: MappingConfig) -> np.ndarray:
    """(K,) True for each track centre (K, 3) whose map object has a shape good enough to reuse."""
    object_ids = local_map.match(centers_m, gate_m=config.match_gate_m, now_ns=now_ns)
    return np.array(
        [
            object_id >= 0
            and local_map.has_good_shape(int(object_id), now_ns=now_ns, max_age_s=config.reuse_max_age_s,
                                         min_points=config.reuse_min_points)
            for object_id in object_ids
        ],
        dtype=bool,
    )


def view_novelty(view_m: np.ndarray, shape_m: np.ndarray, *, distance_m: float) -> float:
    """Share of a CAV's view of an object (N, 3) that lies farther than `distance_m` from the
    map's shape of it (M, 3), both in metres in the same box frame: what the view would add."""
    if len(view_m) == 0:
        return 0.0
    if len(shape_m) == 0:
        return 1.0
    return float(np.mean(cKDTree(shape_m).query(view_m, distance_upper_bound=distance_m)[0] > distance_m))


def without_shape(descriptor: ObjectDescriptor) -> ObjectDescriptor:
    """The descriptor with its box and kinematics only (codec "none", no latent, RF 0)."""
    return dataclasses.replace(descriptor, shape_codec="none", rf=0, shape=b"")


def apply_reuse(descriptors: list[ObjectDescriptor], mask: np.ndarray) -> list[ObjectDescriptor]:
    """`descriptors` with the latents dropped where `mask` (K,) is True."""
    return [without_shape(d) if reused else d for d, reused in zip(descriptors, mask)]


def reuse_saving(descriptors: list[ObjectDescriptor], mask: np.ndarray, *, report: VehicleReport | None = None) -> dict:
    """Encoded report bytes with and without reuse for `descriptors`, counted from real encodings.

    `report` gives the header (ego pose, timings...) to encode around them; a minimal one if None.
    Returns bytes_without_reuse, bytes_with_reuse, saved_bytes, saved_share, reused (count).
    """
    report = report or _bare_report(descriptors)
    without = len(dataclasses.replace(report, objects=list(descriptors)).encode())
    with_reuse = len(dataclasses.replace(report, objects=apply_reuse(descriptors, mask)).encode())
    return {
        "bytes_without_reuse": without,
        "bytes_with_reuse": with_reuse,
        "saved_bytes": without - with_reuse,
        "saved_share": (without - with_reuse) / without if without else 0.0,
        "reused": int(np.count_nonzero(mask)),
    }


def _bare_report(descriptors: list[ObjectDescriptor]) -> VehicleReport:
    stamp_ns = max((d.stamp_ns for d in descriptors), default=0)
    return VehicleReport(vehicle_id=0, frame=0, stamp_ns=stamp_ns, ego_pose=np.zeros(6),
                         ego_velocity_mps=np.zeros(3), timings_ms={}, compute_clock="thread_cpu",
                         policy="adamap-reuse", objects=[])
