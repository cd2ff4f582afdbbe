"""The global map's objects as one table of numpy columns (a row per object)."""

from __future__ import annotations

import numpy as np

from adamap.schema import LABELS

TENTATIVE, CONFIRMED, LOST = 0, 1, 2
STATE_NAMES = ("tentative", "confirmed", "lost")


class ObjectTable:
    """Rows of map objects. Kinematics at `updated_ns`: `x` (M, 4) [X, Y, dX, dY], `P` (M, 4, 4).

    Attributes: `z_m` (M,) centre height, `yaw_rad` (M,), `size_m` (M, 3), `existence` (M,),
    `label_votes` (M, len(LABELS)), `hits` (M,) frames seen, `state` (M,) TENTATIVE/CONFIRMED/LOST,
    `first_seen_ns`, `last_seen_ns`, `shape_stamp_ns` (M,) (0 = no shape yet), `slot` (M,) the
    object's grid in `ShapeGrids`, `object_id` (M,); `viewers` a list of vehicle-id lists.
    """

    COLUMNS = {
        "object_id": ((), np.int64), "x": ((4,), np.float64), "P": ((4, 4), np.float64),
        "updated_ns": ((), np.int64), "z_m": ((), np.float64), "yaw_rad": ((), np.float64),
        "size_m": ((3,), np.float64), "existence": ((), np.float64),
        "label_votes": ((len(LABELS),), np.float64), "hits": ((), np.int64), "state": ((), np.int8),
        "first_seen_ns": ((), np.int64), "last_seen_ns": ((), np.int64),
        "shape_stamp_ns": ((), np.int64), "slot": ((), np.int64),
    }

    def __init__(self):
        for name, (shape, dtype) in self.COLUMNS.items():
            setattr(self, name, np.zeros((0, *shape), dtype))
        self.viewers: list[list[int]] = []

    def __len__(self) -> int:
        return len(self.object_id)

    def append(self, count: int) -> np.ndarray:
        """Add `count` zeroed rows; returns their row indices."""
        start = len(self)
        for name, (shape, dtype) in self.COLUMNS.items():
            setattr(self, name, np.concatenate([getattr(self, name), np.zeros((count, *shape), dtype)]))
        self.viewers.extend([] for _ in range(count))
        return np.arange(start, start + count)

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the rows where `mask` (M,) is True."""
        for name in self.COLUMNS:
            setattr(self, name, getattr(self, name)[mask])
        self.viewers = [viewers for viewers, kept in zip(self.viewers, mask) if kept]

    def row_of(self, object_id: int) -> int:
        row = int(self.rows_of([object_id])[0])
        if row < 0:
            raise KeyError(f"object {object_id} is not in the map")
        return row

    def rows_of(self, object_ids) -> np.ndarray:
        """(K,) the row of each of `object_ids`, -1 where the map does not hold it."""
        wanted = np.asarray(object_ids, np.int64).reshape(-1)
        if len(self) == 0:
            return np.full(len(wanted), -1, np.int64)
        order = np.argsort(self.object_id, kind="stable")
        at = np.minimum(np.searchsorted(self.object_id, wanted, sorter=order), len(order) - 1)
        rows = order[at]
        return np.where(self.object_id[rows] == wanted, rows, -1)

    def resolve(self, low_ids, centers_m, *, modulus: int) -> np.ndarray:
        """(K,) the row of the object whose id modulo `modulus` is each of `low_ids` (K,), the one
        nearest each centre (K, >= 2) where several are; -1 where none is."""
        low_ids = np.asarray(low_ids, np.int64).reshape(-1)
        centers = np.asarray(centers_m, np.float64).reshape(len(low_ids), -1)[:, :2]
        rows = np.full(len(low_ids), -1, np.int64)
        if len(self) == 0 or not len(low_ids):
            return rows
        low = self.object_id % modulus
        order = np.argsort(low, kind="stable")
        starts = np.searchsorted(low, low_ids, sorter=order)
        ends = np.searchsorted(low, low_ids, side="right", sorter=order)
        for k, (start, end) in enumerate(zip(starts.tolist(), ends.tolist())):
            if end - start == 1:
                rows[k] = order[start]
            elif end > start:
                candidates = order[start:end]
                rows[k] = candidates[np.argmin(np.linalg.norm(self.x[candidates, :2] - centers[k], axis=1))]
        return rows
