"""Every system a vehicle can run, behind one interface (`Policy.decide`), by name.

| name | objects | shape |
|---|---|---|
| adamap | graph-based selection | VAE latents, RFs by approximated gradient descent |
| adamap-lite | all | VAE latents at RF 64 |
| adamap-reuse | selection | as adamap; box only where the map has a good shape |
| vips | all | raw points, zstd |
| where2comm | neighbours' blind spots (areas and objects) | raw points, zstd |
| no-select | all | as adamap |
| no-adapt | selection | VAE latents at RF 4 |
| no-represent | selection | raw points, zstd |
| no-track | as adamap | as adamap; the vehicle localizes with the detector alone |
"""

from __future__ import annotations

from adamap.policies.adamap import AdaMap, AdaMapLite, AdaMapReuse, NoAdapt, NoRepresent, NoSelect, NoTrack
from adamap.policies.base import CODECS, Decision, DecisionContext, Policy
from adamap.policies.baselines import Vips, Where2comm

POLICIES: dict[str, type] = {
    policy.name: policy
    for policy in (AdaMap, AdaMapLite, AdaMapReuse, Vips, Where2comm, NoSelect, NoAdapt, NoRepresent, NoTrack)
}
"""Policy classes by name."""


def make_policy(name: str, **options) -> Policy:
    """The policy called `name`, built with `options` (config= an AdaMapConfig, or control=,
    lidar=, profile=); ValueError listing the valid names if `name` is unknown."""
    try:
        policy = POLICIES[name]
    except KeyError:
        raise ValueError(f"unknown policy {name!r}; valid names: {', '.join(POLICIES)}") from None
    return policy(**options)


def describe(name: str) -> str:
    """One line about a policy (its docstring's first line)."""
    return (POLICIES[name].__doc__ or "").strip().splitlines()[0]


__all__ = ["CODECS", "POLICIES", "Decision", "DecisionContext", "Policy", "describe", "make_policy"]
