"""One way to name a sensor source everywhere: `town` (the built-in synthetic town) or `opv2v:PATH`."""

from __future__ import annotations

import dataclasses

from adamap.config import LidarConfig, TownConfig
from adamap.world.source import SensorSource

SPEC_HELP = "write 'town' for the built-in synthetic town or 'opv2v:PATH' for a folder of OPV2V data"


def open_source(spec: str = "town", *, seed: int = 0, cavs=None, frames=None,
                town: TownConfig | None = None, lidar: LidarConfig | None = None) -> SensorSource:
    """The source named by `spec`; `cavs` (a count or ids) and `frames` limit what it serves.

    `seed`, `town` and `lidar` apply to the synthetic town; `seed` overrides `town.seed`.
    """
    text = (spec or "").strip()
    if text == "town":
        from adamap.world.town import TownSource

        config = dataclasses.replace(town or TownConfig(), seed=seed)
        return TownSource(config, lidar, cavs=cavs, frames=frames)
    if text.startswith("opv2v:"):
        path = text[len("opv2v:"):]
        if not path:
            raise ValueError(f"source {spec!r} names no folder: {SPEC_HELP}")
        from adamap.world.opv2v import Opv2vSource

        return Opv2vSource(path, cavs=cavs, frames=frames)
    raise ValueError(f"unknown source {spec!r}: {SPEC_HELP}")
