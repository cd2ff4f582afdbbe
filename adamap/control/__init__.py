"""The control plane: fidelity and latency models, rate prediction, object selection, and the
approximated gradient descent over RFs (paper Sec. 4, Algorithm 1)."""

from adamap.control.agd import RfDecision, optimise_rf
from adamap.control.latency import DESCRIPTOR_BYTES, HEADER_BYTES, LatencyBudget, latency_at_levels_ms, predicted_edge_ms
from adamap.control.profile_model import ProfileModel, cached_profile_model, compile_profile
from adamap.control.rate import RatePredictor, RateSamples
from adamap.control.selection import ObjectBoxes, SelectionResult, prune_star_graphs, select_objects
from adamap.control.visibility import predict_points

__all__ = [
    "DESCRIPTOR_BYTES",
    "HEADER_BYTES",
    "LatencyBudget",
    "ObjectBoxes",
    "ProfileModel",
    "RatePredictor",
    "RateSamples",
    "RfDecision",
    "SelectionResult",
    "cached_profile_model",
    "compile_profile",
    "latency_at_levels_ms",
    "optimise_rf",
    "predict_points",
    "predicted_edge_ms",
    "prune_star_graphs",
    "select_objects",
]
