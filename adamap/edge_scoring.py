"""Scoring the edge's map against a source's ground truth, frame by frame (evaluation only)."""

from __future__ import annotations

import numpy as np

from adamap.config import AdaMapConfig
from adamap.mapping.quality import IdentityTracker, box_to_world, map_quality


def make_scorer(spec: str, config: AdaMapConfig):
    """A function (frame, runtime) -> quality dict, for the source named `spec` (e.g. town)."""
    from adamap.world.sources import open_source

    source = open_source(spec, seed=config.town.seed, cavs=config.fleet.cavs, frames=config.fleet.frames,
                         town=config.town, lidar=config.lidar)
    cavs = np.array(list(source.cav_ids)[: config.fleet.cavs])
    tracker = IdentityTracker()
    every = config.mapping.quality_shape_every_frames if config.fleet.clock == "lockstep" else 0  # real time: no stalls
    surface = getattr(source, "surface_box_frame", None)

    def score(frame: int, runtime) -> dict | None:
        if frame >= source.num_frames:
            return None
        truth = source.truth(frame)
        rows = np.flatnonzero(np.isin(truth.vehicle_ids, cavs))
        stamp_ns = int(round(frame * 1e9 / source.rate_hz))

        def true_surface(vehicle_id: int) -> np.ndarray:
            row = truth.index_of(vehicle_id)
            return box_to_world(surface(vehicle_id), center_m=truth.centers[row], yaw_rad=float(truth.yaws[row]),
                                size_m=truth.sizes[row])

        shapes = surface is not None and every > 0 and frame % every == every - 1
        return map_quality(runtime.map.map_objects(), truth, truth.centers[rows, :2], config=config.mapping,
                           stamp_ns=stamp_ns, tracker=tracker, true_surface=true_surface if shapes else None)

    return score
