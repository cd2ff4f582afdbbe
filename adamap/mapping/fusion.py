"""Multi-view fusion of objects' reconstructed clouds in their box frames.

Every cloud an object receives (from any CAV, any frame) is already in the object's box frame:
centred on the box, yaw-aligned and divided by the half-sizes, so views of one object are
registered up to the box fit's noise without ICP. Fusion accumulates them into a voxel grid of
`fuse_grid`^3 cells over [-1, 1]^3 per object, keeping in each cell the point count and the sum
of the points; the fused cloud is the occupied cells' mean points, the most observed first,
within the point budget. Each cell is one fused point, so the fused cloud is evenly spread over
the observed surface (a voxel down-sampling that sees every view ever received).

The grids of all objects live in one pool of slots, so that a frame's views are fused with a
handful of `np.bincount` calls whatever the number of objects.
"""

from __future__ import annotations

import numpy as np

OUTLIER_BOX = 1.5
"""Box-frame coordinates beyond this (in half-sizes) are dropped as outliers of a reconstruction."""


class ShapeGrids:
    """Voxel grids of fused box-frame clouds, one slot per map object.

    `counts` (capacity, cells) float32 points per cell; `sums` (3, capacity, cells) float32 their
    coordinate sums (axis first, so each axis accumulates into contiguous memory).
    """

    def __init__(self, *, grid: int, budget_points: int, capacity: int = 512):
        self.grid = int(grid)
        self.cells = self.grid**3
        self.budget_points = int(budget_points)
        self.counts = np.zeros((capacity, self.cells), np.float32)
        self.sums = np.zeros((3, capacity, self.cells), np.float32)
        self._occupied = np.zeros(capacity, np.int64)
        self._dirty = np.zeros(capacity, bool)
        self._free = list(range(capacity - 1, -1, -1))

    def allocate(self) -> int:
        """A fresh empty slot."""
        if not self._free:
            self._grow()
        return self._free.pop()

    def prefault(self) -> None:
        """Write the free slots' memory once. `np.zeros` maps its pages lazily, so otherwise the
        first frame of a fleet, which creates every object it sees, pays a page fault for each 4
        KiB of their grids as it fuses them: at 150 CAVs, 66 of that frame's 201 ms of edge work
        here (6 in a later frame)."""
        free = np.array(self._free, np.int64)
        self.counts[free] = 0.0
        self.sums[:, free] = 0.0

    def release(self, slot: int) -> None:
        """Empty `slot` and give it back to the pool."""
        self.counts[slot] = 0
        self.sums[:, slot] = 0
        self._occupied[slot] = 0
        self._dirty[slot] = False
        self._free.append(slot)

    def _grow(self) -> None:
        """Double the pool (np.zeros maps zero pages lazily, so only the copy costs)."""
        old = len(self.counts)
        counts, sums = np.zeros((2 * old, self.cells), np.float32), np.zeros((3, 2 * old, self.cells), np.float32)
        counts[:old], sums[:, :old] = self.counts, self.sums
        self.counts, self.sums = counts, sums
        self._occupied = np.concatenate([self._occupied, np.zeros_like(self._occupied)])
        self._dirty = np.concatenate([self._dirty, np.zeros_like(self._dirty)])
        self._free.extend(range(2 * old - 1, old - 1, -1))

    def add(self, slots: np.ndarray, clouds: list[np.ndarray], *, points_per_view: int, offset: int = 0) -> int:
        """Fuse box-frame `clouds` (each (N, 3)) into the grids of `slots` (one per cloud).

        Each cloud contributes at most `points_per_view` evenly strided points, starting at
        `offset` modulo the stride (vary it by frame so that successive views add other
        points). Returns the number of points fused.
        """
        points, owners = _stack_views(np.asarray(slots, np.int64), clouds, points_per_view=points_per_view, offset=offset)
        columns = np.ascontiguousarray(points.T)  # (3, P): each axis contiguous
        keep = np.abs(columns).max(axis=0) <= OUTLIER_BOX
        key = owners * self.cells + self.cell_of_columns(columns)
        key, columns = key[keep], columns[:, keep]
        np.add.at(self.counts.reshape(-1), key, np.ones(len(key), np.float32))
        flat_sums = self.sums.reshape(3, -1)
        for axis in range(3):
            np.add.at(flat_sums[axis], key, columns[axis])
        self._dirty[np.unique(slots)] = True
        return len(key)

    def merge(self, into: int, source: int) -> None:
        """Add the grid of slot `source` to slot `into`."""
        self.counts[into] += self.counts[source]
        self.sums[:, into] += self.sums[:, source]
        self._dirty[into] = True

    def cell_of_columns(self, columns: np.ndarray) -> np.ndarray:
        """(N,) flat cell index of box-frame points given as columns (3, N), clipped into the grid."""
        index = ((columns + np.float32(1.0)) * np.float32(0.5 * self.grid)).astype(np.intp)
        np.clip(index, 0, self.grid - 1, out=index)
        return (index[0] * self.grid + index[1]) * self.grid + index[2]

    def occupied(self, slot: int) -> int:
        """Occupied cells of `slot`."""
        if self._dirty[slot]:
            self._occupied[slot] = np.count_nonzero(self.counts[slot])
            self._dirty[slot] = False
        return int(self._occupied[slot])

    def quality(self, slot: int) -> int:
        """Points of the fused cloud of `slot` (occupied cells, within the budget)."""
        return min(self.occupied(slot), self.budget_points)

    def cloud(self, slot: int) -> np.ndarray:
        """(quality, 3) float32 fused cloud of `slot`: mean points of its most observed cells."""
        counts = self.counts[slot]
        cells = np.flatnonzero(counts)
        if len(cells) > self.budget_points:
            cells = cells[np.argsort(-counts[cells], kind="stable")[: self.budget_points]]
            cells.sort()
        return (self.sums[:, slot, cells] / counts[cells]).T.copy()


def _stack_views(owners: np.ndarray, clouds: list[np.ndarray], *, points_per_view: int, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """The strided points of every cloud (P, 3) and the owner of each point (P,)."""
    if not clouds:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int64)
    lengths = np.fromiter((len(cloud) for cloud in clouds), np.int64, len(clouds))
    strides = np.maximum(1, -(-lengths // points_per_view))
    parts = [cloud[offset % stride :: stride] for cloud, stride in zip(clouds, strides.tolist())]
    counts = (lengths - offset % strides + strides - 1) // strides
    return np.concatenate(parts).astype(np.float32, copy=False), np.repeat(owners, counts)


def downsample(cloud: np.ndarray, *, points: int, seed: int) -> np.ndarray:
    """At most `points` rows of `cloud` chosen at random (seeded): an even cover of a voxel cloud."""
    if len(cloud) <= points:
        return cloud
    rng = np.random.default_rng(seed)
    return cloud[np.sort(rng.choice(len(cloud), size=points, replace=False))]


def choose_views(rows: np.ndarray, rf: np.ndarray, vehicle_ids: np.ndarray, *, frame: int, per_object: int,
                 already: np.ndarray | None = None) -> np.ndarray:
    """Sorted indices of the views (rows (V,) map row, rf (V,), vehicle_ids (V,)) to fuse:
    at most `per_object` per map row, less `already` (V,) the views of its row fused before in
    this frame, lowest RF first, ties taken in an order of the CAVs that changes every frame (so
    that successive frames fuse other viewpoints)."""
    if per_object <= 0 or len(rows) == 0:
        return np.zeros(0, np.int64)
    quota = per_object if already is None else per_object - np.asarray(already)
    turn = (vehicle_ids.astype(np.uint64) * np.uint64(2654435761) + np.uint64(frame) * np.uint64(40503)) % np.uint64(2**32)
    order = np.lexsort((turn, rf, rows))
    sorted_rows = rows[order]
    starts = np.flatnonzero(np.r_[True, sorted_rows[1:] != sorted_rows[:-1]])
    position = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
    return np.sort(order[position < (quota if np.isscalar(quota) else quota[order])])
