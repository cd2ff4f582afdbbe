"""Graph-based object selection (paper Sec. 4.3.2), agreed by every CAV without talking.

For each object and each of its sub-spaces, a star graph links the object to every CAV that is
predicted to see points there (`visibility.predict_points`), the edge's value being the
predicted points. Edges are removed least value first while the remaining sum stays at or
above the space-density threshold; edges of no points are always removed. A viewer that keeps an
edge in any sub-space is a *kept viewer* of the object, and a CAV sends an object exactly when
it is one of its kept viewers.

Every CAV computes the same graphs from the same shared inputs (object boxes from the shared
map, the CAVs' LiDAR positions), and ties are broken by vehicle id (of equal edges the higher
id goes first), so the decisions agree. Since removal stops above a positive threshold, a sub-space
that any viewer sees keeps at least one viewer: no object that some CAV is predicted to see is
dropped by all of them. An object no CAV is predicted to see is kept by whoever detected it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.config import ControlConfig, LidarConfig
from adamap.control.visibility import ObjectBoxes, predict_points

__all__ = ["ObjectBoxes", "SelectionResult", "prune_star_graphs", "select_objects"]


@dataclass
class SelectionResult:
    """The selection for K objects and V viewers (sorted vehicle ids).

    keep (K,): the ego sends the object; predicted_points (K, V, Q) per sub-space;
    viewer_ids (V,); kept_edges (K, V, Q) the star graphs' remaining edges; kept_viewers: per
    object, the vehicle ids that send it.
    """

    keep: np.ndarray
    predicted_points: np.ndarray
    viewer_ids: np.ndarray
    kept_edges: np.ndarray
    kept_viewers: list[list[int]]


def prune_star_graphs(points: np.ndarray, viewer_ids: np.ndarray, *, threshold: float) -> np.ndarray:
    """(K, V, Q) the edges that remain of each star graph (K x Q graphs over V viewers)."""
    values = np.moveaxis(points, 1, 2)
    order = np.lexsort((np.broadcast_to(-np.asarray(viewer_ids), values.shape), values), axis=-1)
    ordered = np.take_along_axis(values, order, axis=-1)
    removed_sum = np.cumsum(ordered, axis=-1)
    remaining = removed_sum[..., -1:] - removed_sum
    removed = (remaining >= threshold) | (ordered <= 0)
    kept = np.empty_like(removed)
    np.put_along_axis(kept, order, ~removed, axis=-1)
    return np.moveaxis(kept, 2, 1)


def select_objects(
    *,
    ego_id: int,
    objects: ObjectBoxes,
    viewers: dict[int, np.ndarray],
    occluders: ObjectBoxes,
    config: ControlConfig,
    lidar: LidarConfig | None = None,
) -> SelectionResult:
    """Which of the ego's K detected objects it sends; `viewers` maps vehicle id to LiDAR (3,)."""
    if ego_id not in viewers:
        raise ValueError(f"the ego {ego_id} must be among the viewers")
    viewer_ids = np.array(sorted(viewers), dtype=np.int64)
    positions = np.array([viewers[vehicle_id] for vehicle_id in viewer_ids], dtype=np.float64).reshape(-1, 3)
    points = predict_points(
        objects=objects,
        viewers_m=positions,
        occluders=occluders,
        lidar=lidar or LidarConfig(),
        subspaces=config.subspaces,
        samples=config.face_samples,
    )
    active = np.flatnonzero((points > 0).any(axis=(0, 2)))
    kept_edges = np.zeros(points.shape, dtype=bool)
    kept_edges[:, active] = prune_star_graphs(points[:, active], viewer_ids[active], threshold=config.density_threshold)
    kept_viewer = kept_edges.any(axis=2)
    unseen = ~(points > 0).any(axis=(1, 2))
    ego_column = int(np.searchsorted(viewer_ids, ego_id))
    keep = kept_viewer[:, ego_column] | unseen
    kept_viewers = [viewer_ids[row].tolist() for row in kept_viewer]
    return SelectionResult(keep, points, viewer_ids, kept_edges, kept_viewers)
