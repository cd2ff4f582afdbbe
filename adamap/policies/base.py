"""The one interface of every system a vehicle can run: `Policy.decide(context) -> Decision`."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from adamap.config import ControlConfig, LidarConfig
from adamap.control.latency import LatencyBudget
from adamap.control.rate import RatePredictor
from adamap.control.selection import ObjectBoxes

CODECS = ("none", "vae-float16", "vae-int8", "zstd-float32")
"""Shape codecs a decision may choose (names of `adamap.schema.SHAPE_CODECS`)."""


@dataclass
class DecisionContext:
    """What a CAV knows when it decides, for its K detected objects.

    objects: the K boxes in the world frame (from the shared map where matched, so that every
    CAV sees the same box), or the same as centers_m (K, 3), sizes_m (K, 3), yaws_rad (K,);
    num_points (K,) raw points of each; has_good_shape (K,) the map already holds a good shape
    of it; map_agrees (K,) the map saw it lately and predicts it where the CAV sees it;
    viewers: vehicle id -> LiDAR position (3,) of the CAVs, to which the ego's
    lidar_position_m is added when given; occluders: the boxes that may block a view (the
    map's objects; default: the detected objects); rates: the ego's `RatePredictor`; profile:
    the dataset D (default: the policy's own, else the shipped one); budget: the RF-independent
    parts of the latency, to which localize_ms (this frame's localization) is added;
    previous_log2_rf (K,) / previous_lambda: the last frame's optimiser state for these objects
    (NaN where new), a warm start; scan_xy_m (N, 2) the world x, y of the scan's points outside
    the detected objects, given only to a policy whose `wants_scan` is True.
    """

    vehicle_id: int
    num_points: np.ndarray
    rates: RatePredictor
    objects: ObjectBoxes | None = None
    centers_m: np.ndarray | None = None
    sizes_m: np.ndarray | None = None
    yaws_rad: np.ndarray | None = None
    viewers: dict[int, np.ndarray] = field(default_factory=dict)
    lidar_position_m: np.ndarray | None = None
    occluders: ObjectBoxes | None = None
    profile: object | None = None
    has_good_shape: np.ndarray | None = None
    map_agrees: np.ndarray | None = None
    budget: LatencyBudget = field(default_factory=LatencyBudget)
    localize_ms: float = 0.0
    previous_log2_rf: np.ndarray | None = None
    previous_lambda: float = 0.0
    rng: np.random.Generator | None = None
    scan_xy_m: np.ndarray | None = None

    def __post_init__(self):
        self.num_points = np.asarray(self.num_points, dtype=np.int64).reshape(-1)
        if self.objects is None:
            self.objects = ObjectBoxes(
                np.zeros((0, 3)) if self.centers_m is None else self.centers_m,
                np.zeros((0, 3)) if self.sizes_m is None else self.sizes_m,
                np.zeros(0) if self.yaws_rad is None else self.yaws_rad,
            )
        if self.occluders is None:
            self.occluders = self.objects
        if self.lidar_position_m is not None and self.vehicle_id not in self.viewers:
            self.viewers = {**self.viewers, self.vehicle_id: np.asarray(self.lidar_position_m, dtype=np.float64)}
        if self.has_good_shape is None:
            self.has_good_shape = np.zeros(len(self.num_points), dtype=bool)
        self.has_good_shape = np.asarray(self.has_good_shape, dtype=bool).reshape(-1)
        if self.map_agrees is None:
            self.map_agrees = np.zeros(len(self.num_points), dtype=bool)
        self.map_agrees = np.asarray(self.map_agrees, dtype=bool).reshape(-1)
        if len(self.objects) != len(self.num_points) or len(self.has_good_shape) != len(self.num_points) \
                or len(self.map_agrees) != len(self.num_points):
            raise ValueError("objects, num_points, has_good_shape and map_agrees must have one entry per object")

    def latency_budget(self) -> LatencyBudget:
        """The budget with this frame's localization time added to the other latency."""
        return dataclasses.replace(self.budget, other_ms=self.budget.other_ms + self.localize_ms)


@dataclass
class Decision:
    """Per object (K,): send, shape codec, RF (0 when not a VAE latent); plus diagnostics.

    log2_rf (K,) relaxed RFs (NaN where not optimised) and final_lambda are the warm start of
    the next frame; predicted_p the sampled Prob(L <= H) (NaN when not optimised); select_ms and
    optimise_ms the time each step took (wall clock, milliseconds); send_scan (N,) which of the
    context's scan points to send besides the objects (None: none; Where2comm's blind-spot areas);
    keep_alive (K,) which of the sent objects go as a keep-alive row, not a descriptor (None: none;
    AdaMap-Reuse's measurements of objects whose shape the map holds).
    """

    send: np.ndarray
    codecs: list[str]
    rfs: np.ndarray
    log2_rf: np.ndarray
    final_lambda: float = 0.0
    predicted_p: float = float("nan")
    select_ms: float = 0.0
    optimise_ms: float = 0.0
    send_scan: np.ndarray | None = None
    keep_alive: np.ndarray | None = None


class Policy(Protocol):
    """A system the vehicle agent runs; `localization` says which localizer it uses."""

    name: str
    localization: str

    def decide(self, context: DecisionContext) -> Decision: ...


def uniform_decision(count: int, *, send: np.ndarray | bool, codec: str, rf: int = 0) -> Decision:
    """Every sent object with the same codec (and RF); unsent objects get codec "none"."""
    send = np.broadcast_to(np.asarray(send, dtype=bool), (count,)).copy()
    return Decision(
        send=send,
        codecs=[codec if chosen else "none" for chosen in send],
        rfs=np.where(send, rf, 0).astype(np.int64),
        log2_rf=np.full(count, np.nan),
    )


def defaults(context: DecisionContext, control: ControlConfig | None, lidar: LidarConfig | None):
    """The configs a policy was built with, or the defaults; and the context's generator."""
    return control or ControlConfig(), lidar or LidarConfig(), context.rng or np.random.default_rng()


class PolicyBase:
    """Configs of a policy: `control`, `lidar`, a `profile`, or a whole AdaMapConfig `config`."""

    name = ""
    localization = "hybrid"
    wants_scan = False
    """Whether `decide` reads the context's `scan_xy_m`."""

    def __init__(self, *, config=None, control: ControlConfig | None = None, lidar: LidarConfig | None = None, profile=None):
        self.control = control or (config.control if config is not None else None)
        self.lidar = lidar or (config.lidar if config is not None else None)
        self.profile = profile

    def profile_for(self, context: DecisionContext):
        """The context's profile, else this policy's, else the one shipped with the weights."""
        if context.profile is not None:
            return context.profile
        if self.profile is None:
            self.profile = shipped_profile()
        return self.profile


@functools.cache
def shipped_profile():
    """The profile shipped with the weights, read once per process and shared by every policy
    (a profile is read-only): reading it takes about 14 ms, which a CAV's first frame paid when
    each of a process's CAVs read its own, and the optimiser's compiled form of it
    (`cached_profile_model`) is cached per profile object."""
    from adamap.representation.profile import load_profile

    return load_profile()
