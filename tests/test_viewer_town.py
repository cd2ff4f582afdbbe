"""The viewer's map state against the vehicles' LocalMap, and the town's static layout."""

from __future__ import annotations

import uuid

import numpy as np
import rerun as rr

from adamap.mapping.local_map import LocalMap
from adamap.viewer import MapLogger, MapState, static_layout_of
from adamap.viewer.readback import latest, recording_rows
from adamap.viewer.synthetic import synthetic_run


def test_map_state_agrees_with_the_local_map():
    run = synthetic_run(frames=12, cars=8, cavs=3, snapshot_every=5)
    state, local = MapState(), LocalMap()
    for frame in run:
        state.apply(frame.update)
        local.apply(frame.update)
        assert set(state.objects) == {obj.object_id for obj in local.objects()}
        for obj in local.objects():
            mine = state.objects[obj.object_id]
            np.testing.assert_allclose(mine.center_m, obj.center_m)
            np.testing.assert_allclose(mine.size_m, obj.size_m)
            np.testing.assert_array_equal(mine.shape_points, obj.shape_points)


def test_the_town_layout_is_logged_once(tmp_path):
    from adamap.world.sources import open_source

    layout = static_layout_of(open_source("town", seed=0, cavs=0, frames=1))
    assert layout is not None and len(layout.road_strips) > 4 and layout.box_is_building.any()
    assert static_layout_of(object()) is None
    rr.set_strict_mode(True)
    try:
        rec = rr.RecordingStream("adamap-test", recording_id=str(uuid.uuid4()))
        rec.save(str(tmp_path / "town.rrd"))
        MapLogger(rec).log_layout(layout)
        rec.flush()
        rec.disconnect()
    finally:
        rr.set_strict_mode(False)
    rows = recording_rows(tmp_path / "town.rrd")
    assert len(latest(rows, "/world/town/roads", "LineStrips3D:strips")) == len(layout.road_strips)
    assert len(latest(rows, "/world/town/buildings", "Boxes3D:centers")) == int(layout.box_is_building.sum())
    assert all(row["static"] for row in rows["/world/town/buildings"])
