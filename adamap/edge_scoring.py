"""Scoring the edge's map against a source's ground truth, frame by frame (evaluation only)."""

from __future__ import annotations

import numpy as np

from adamap.config import AdaMapConfig
from adamap.mapping.quality import IdentityTracker, map_quality


def make_scorer(spec: str, config: AdaMapConfig):
    """A function (frame, runtime) -> quality dict, for the source named `spec` (e.g. town)."""
    from adamap.world.sources import open_source

    source = open_source(spec, seed=config.town.seed, cavs=config.fleet.cavs, frames=config.fleet.frames,
                         town=config.town, lidar=config.lidar)
    cavs = np.array(list(source.cav_ids)[: config.fleet.cavs])
    tracker = IdentityTracker()

    def score(frame: int, runtime) -> dict | None:
        if frame >= source.num_frames:
            return None
        truth = source.truth(frame)
        rows = np.flatnonzero(np.isin(truth.vehicle_ids, cavs))
        stamp_ns = int(round(frame * 1e9 / source.rate_hz))
        return map_quality(runtime.map.map_objects(), truth, truth.centers[rows, :2], config=config.mapping,
                           stamp_ns=stamp_ns, tracker=tracker)

    return score
