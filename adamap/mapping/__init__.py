"""The edge's global map (predictive matching, multi-view fusion, map updates) and the vehicles' local maps."""

from adamap.mapping.global_map import GlobalMap, IngestStats, Observation
from adamap.mapping.local_map import LocalMap, predicted_center
from adamap.mapping.quality import IdentityTracker, map_quality
from adamap.mapping.reuse import apply_reuse, reuse_mask, reuse_saving, without_shape
from adamap.mapping.updates import UpdatePublisher

__all__ = [
    "GlobalMap", "IngestStats", "Observation", "LocalMap", "predicted_center", "IdentityTracker",
    "map_quality", "apply_reuse", "reuse_mask", "reuse_saving", "without_shape",
    "UpdatePublisher",
]
