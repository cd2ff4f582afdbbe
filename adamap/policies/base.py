"""The one interface of every system a vehicle can run: `Policy.decide(context) -> Decision`."""

from __future__ import annotations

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
    CAV sees the same box); num_points (K,) raw points of each; has_good_shape (K,) the map
    already holds a good shape of it; viewers: vehicle id -> LiDAR position (3,) of every CAV
    (the ego included); occluders: every box that may block a view (the map's objects);
    rate_predictor: the ego's R_w / R_e predictor; profile: the dataset D; budget: the
    RF-independent parts of the latency; previous_log2_rf (K,) / previous_lambda: the last
    frame's optimiser state for these objects (NaN where new), a warm start.
    """

    vehicle_id: int
    objects: ObjectBoxes
    num_points: np.ndarray
    viewers: dict[int, np.ndarray]
    occluders: ObjectBoxes
    rate_predictor: RatePredictor
    profile: object
    has_good_shape: np.ndarray | None = None
    budget: LatencyBudget = field(default_factory=LatencyBudget)
    previous_log2_rf: np.ndarray | None = None
    previous_lambda: float = 0.0
    rng: np.random.Generator | None = None

    def __post_init__(self):
        self.num_points = np.asarray(self.num_points, dtype=np.int64).reshape(-1)
        if self.has_good_shape is None:
            self.has_good_shape = np.zeros(len(self.num_points), dtype=bool)
        if len(self.objects) != len(self.num_points) or len(self.has_good_shape) != len(self.num_points):
            raise ValueError("objects, num_points and has_good_shape must have one entry per object")


@dataclass
class Decision:
    """Per object (K,): send, shape codec, RF (0 when not a VAE latent); plus diagnostics.

    log2_rf (K,) relaxed RFs (NaN where not optimised) and final_lambda are the warm start of
    the next frame; predicted_p the sampled Prob(L <= H) (NaN when not optimised); select_ms and
    optimise_ms the time each step took (wall clock, milliseconds).
    """

    send: np.ndarray
    codecs: list[str]
    rfs: np.ndarray
    log2_rf: np.ndarray
    final_lambda: float = 0.0
    predicted_p: float = float("nan")
    select_ms: float = 0.0
    optimise_ms: float = 0.0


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
