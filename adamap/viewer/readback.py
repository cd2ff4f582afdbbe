"""Read a saved recording back: the latest logged value of each entity's components, by entity.

For tests and for checking a recording without a viewer (Rerun 0.41 has no `rerun.dataframe`).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import pyarrow as pa
import rerun.chunk as rrc


def recording_rows(path: str | Path) -> dict[str, list[dict]]:
    """Every logged row of a recording, by entity path (leading '/'), sorted by `frame` then log order.

    A row maps component column names (e.g. "Boxes3D:centers") to Python values, with the
    `frame` sequence (None for static rows) and "static".
    """
    rows: dict[str, list[dict]] = defaultdict(list)
    store = rrc.RrdReader(str(path)).store()
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        columns = {name: _column(batch.column(name)) for name in batch.schema.names
                   if name not in ("rerun.controls.RowId", "log_time", "sensing_time")}
        for i in range(batch.num_rows):
            row = {name: values[i] for name, values in columns.items()}
            row.setdefault("frame", None)
            row["static"] = chunk.is_static
            rows[str(chunk.entity_path)].append(row)
    for entity_rows in rows.values():
        entity_rows.sort(key=lambda row: -1 if row["frame"] is None else row["frame"])
    return dict(rows)


def _column(array: pa.Array) -> list:
    if pa.types.is_timestamp(array.type) or pa.types.is_duration(array.type):
        array = array.cast(pa.int64())
    return array.to_pylist()


def latest(rows: dict[str, list[dict]], entity: str, component: str):
    """The newest non-null value of `component` at `entity` (e.g. "/world/objects/3", "Boxes3D:centers")."""
    for row in reversed(rows.get(entity, [])):
        if row.get(component) is not None:
            return row[component]
    return None
