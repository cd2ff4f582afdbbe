"""The live map viewer (Rerun): pure functions and a logger from adamap messages to Rerun calls.

    rec = rr.RecordingStream("adamap")
    logger = MapLogger(rec)
    logger.log_update(update)            # MapUpdate (delta or snapshot)
    logger.log_report(report)            # VehicleReport: colours by RF
    run_viewer(bus, logger)              # the live loop over a Bus or MemoryBus
"""

from adamap.viewer.blueprint import default_blueprint
from adamap.viewer.live import ViewerLoop, ViewerStats, run_viewer
from adamap.viewer.logger import MapLogger
from adamap.viewer.replay import ReplayStats, replay_run
from adamap.viewer.state import Changes, MapState
from adamap.viewer.style import ViewerStyle
from adamap.viewer.town import StaticLayout, static_layout_of
from adamap.viewer.updatelog import MAP_UPDATES, MapUpdateLog, read_map_updates

__all__ = [
    "MAP_UPDATES", "Changes", "MapLogger", "MapState", "MapUpdateLog", "ReplayStats", "StaticLayout",
    "ViewerLoop", "ViewerStats", "ViewerStyle", "default_blueprint", "read_map_updates", "replay_run",
    "run_viewer", "static_layout_of",
]
