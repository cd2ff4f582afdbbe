"""Predictive matching: received descriptors to map objects at their predicted locations.

Each descriptor goes to the object whose predicted centre is nearest within the gate. Several
CAVs may see one object, so an object takes many descriptors (many-to-one), but never two from
the same CAV: where one CAV's descriptors compete for an object, a Hungarian assignment over
that CAV's descriptors and their candidate objects settles it. Descriptors that match nothing
are clustered across CAVs (again at most one per CAV per cluster) into new objects.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

CANDIDATES = 4
"""Nearest objects considered per descriptor when one CAV's descriptors compete."""
_INFEASIBLE = 1e9


def match_to_objects(
    predicted_xy: np.ndarray, descriptor_xy: np.ndarray, vehicle_ids: np.ndarray, *, gate_m: float
) -> np.ndarray:
    """(K,) index into `predicted_xy` (M, 2) for each descriptor (K, 2), -1 where none within the gate."""
    matches = np.full(len(descriptor_xy), -1, np.int64)
    if len(predicted_xy) == 0 or len(descriptor_xy) == 0:
        return matches
    k = min(CANDIDATES, len(predicted_xy))
    dist, idx = cKDTree(predicted_xy).query(descriptor_xy, k=k, distance_upper_bound=gate_m)
    dist, idx = dist.reshape(len(descriptor_xy), k), idx.reshape(len(descriptor_xy), k)
    within = np.isfinite(dist[:, 0])
    matches[within] = idx[within, 0]
    for vehicle in _vehicles_in_conflict(matches, vehicle_ids):
        rows = np.flatnonzero(vehicle_ids == vehicle)
        matches[rows] = _assign(dist[rows], idx[rows], gate_m=gate_m)
    return matches


def _vehicles_in_conflict(matches: np.ndarray, vehicle_ids: np.ndarray) -> np.ndarray:
    """Vehicles with two or more descriptors matched to one object."""
    matched = matches >= 0
    span = int(matches.max(initial=0)) + 1
    pairs = np.sort(vehicle_ids[matched].astype(np.int64) * span + matches[matched])
    repeated = pairs[1:][pairs[1:] == pairs[:-1]]
    return np.unique(repeated // span)


def _assign(dist: np.ndarray, idx: np.ndarray, *, gate_m: float) -> np.ndarray:
    """One-to-one assignment of rows to their candidate objects (dist, idx (R, k)) within the gate."""
    columns = np.unique(idx[np.isfinite(dist)])
    cost = np.full((len(dist), len(columns)), _INFEASIBLE)
    rows, cand = np.nonzero(np.isfinite(dist))
    cost[rows, np.searchsorted(columns, idx[rows, cand])] = dist[rows, cand]
    result = np.full(len(dist), -1, np.int64)
    r, c = linear_sum_assignment(cost)
    ok = cost[r, c] <= gate_m
    result[r[ok]] = columns[c[ok]]
    return result


def cluster_unmatched(xy: np.ndarray, vehicle_ids: np.ndarray, *, gate_m: float) -> np.ndarray:
    """(U,) cluster label of each unmatched descriptor (U, 2): one new object per cluster.

    Descriptors chained by distances within the gate form candidate groups; a group with at
    most one descriptor per CAV and every member within the gate of its mean is one cluster.
    Other groups are split by taking their CAVs in turn: each CAV's descriptors join the
    clusters made so far (one-to-one, within the gate of a cluster's running mean) or start new.
    """
    labels = np.full(len(xy), -1, np.int64)
    if len(xy) == 0:
        return labels
    pairs = cKDTree(xy).query_pairs(gate_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(xy), len(xy)))
    _, component = connected_components(graph, directed=False)
    order = np.argsort(component, kind="stable")
    bounds = np.flatnonzero(np.diff(component[order])) + 1
    count = 0
    for members in np.split(order, bounds):
        if _is_one_object(xy[members], vehicle_ids[members], gate_m=gate_m):
            labels[members] = count
            count += 1
            continue
        local = _cluster_by_vehicle(xy[members], vehicle_ids[members], gate_m=gate_m)
        labels[members] = count + local
        count += int(local.max()) + 1
    return labels


def _is_one_object(xy: np.ndarray, vehicle_ids: np.ndarray, *, gate_m: float) -> bool:
    if len(xy) == 1:
        return True
    if len(np.unique(vehicle_ids)) < len(vehicle_ids):
        return False
    return bool(np.max(np.linalg.norm(xy - xy.mean(axis=0), axis=1)) <= gate_m)


def _cluster_by_vehicle(xy: np.ndarray, vehicle_ids: np.ndarray, *, gate_m: float) -> np.ndarray:
    labels = np.full(len(xy), -1, np.int64)
    centers = np.zeros((len(xy), 2))
    members = np.zeros(len(xy))
    count = 0
    for vehicle in np.unique(vehicle_ids):
        rows = np.flatnonzero(vehicle_ids == vehicle)
        joined = np.full(len(rows), -1, np.int64)
        if count:
            cost = np.linalg.norm(xy[rows, None, :] - centers[None, :count, :], axis=2)
            r, c = linear_sum_assignment(np.where(cost <= gate_m, cost, _INFEASIBLE))
            ok = cost[r, c] <= gate_m
            joined[r[ok]] = c[ok]
        fresh = joined < 0
        joined[fresh] = np.arange(count, count + fresh.sum())
        count += int(fresh.sum())
        members[joined] += 1
        centers[joined] += (xy[rows] - centers[joined]) / members[joined, None]
        labels[rows] = joined
    return labels
