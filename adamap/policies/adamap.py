"""AdaMap and its variants, composed from three choices: which objects, which RF, which codec.

- selection: "graph" (graph-based selection) or "all";
- rf: "agd" (Algorithm 1), "cheapest" (the most compressed level of the optimiser's ladder of
  D), or a fixed RF (float16 latent);
- codec: "vae" (latents) or "zstd" (raw points, zstd-compressed float32);
- reuse: an object the map already tracks where the CAV sees it, with a good shape, is not sent;
  any other object whose shape the map holds goes as a keep-alive row (its map id and the CAV's
  measurement: the edge takes size, height and label from the map), whether the map saw it too
  long ago or predicts it off; only an object without a good shape in the map goes with a
  latent (at a fleet's first frame, every object a CAV selects: the map holds nothing yet),
  which the vehicle sends with the object's row where the map holds the object and in a
  descriptor where it does not (`VehicleReport.row_shapes`). The map keeps a shape for the
  object's life, so AdaMap-Reuse sends it at the cheapest level (with the shipped D: RF 64 in int8, 18 bytes; its mean loss in D 6 % above RF
  4's), where the optimiser would spend on it whatever the latency budget leaves.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from adamap.control.agd import optimise_rf
from adamap.control.profile_model import cached_profile_model
from adamap.control.selection import select_objects
from adamap.policies.base import Decision, DecisionContext, PolicyBase, defaults
from adamap.schema import KEEP_ALIVE_BYTES


class AdaMapFamily(PolicyBase):
    """A policy of the AdaMap family; subclasses set the class attributes."""

    name = "adamap"
    localization = "hybrid"
    selection = "graph"
    rf: str | int = "agd"
    codec = "vae"
    reuse = False

    def decide(self, context: DecisionContext) -> Decision:
        control, lidar, rng = defaults(context, self.control, self.lidar)
        count = len(context.num_points)
        started = time.perf_counter()
        send = self._select(context, control, lidar)
        selected_ms = time.perf_counter()
        keep_alive, shaped = np.zeros(count, dtype=bool), send
        if self.reuse:
            send = send & ~(context.has_good_shape & context.map_agrees)
            keep_alive = send & context.has_good_shape
            shaped = send & ~keep_alive
        codecs = ["none"] * count
        rfs = np.zeros(count, dtype=np.int64)
        log2_rf = np.full(count, np.nan)
        decision = Decision(send=send, codecs=codecs, rfs=rfs, log2_rf=log2_rf, keep_alive=keep_alive if self.reuse else None)
        if self.codec == "zstd":
            for index in np.flatnonzero(shaped):
                codecs[index] = "zstd-float32"
        elif self.rf == "agd":
            self._optimise(context, control, rng, shaped, decision, keep_alive_count=int(keep_alive.sum()))
        elif self.rf == "cheapest":
            ladder = cached_profile_model(self.profile_for(context), precisions=control.precisions, min_gain=control.level_min_gain)
            for index in np.flatnonzero(shaped):
                codecs[index], rfs[index] = f"vae-{ladder.precisions[-1]}", int(ladder.rfs[-1])
                log2_rf[index] = ladder.highest
        else:
            for index in np.flatnonzero(shaped):
                codecs[index], rfs[index] = "vae-float16", int(self.rf)
        decision.select_ms = (selected_ms - started) * 1e3
        decision.optimise_ms = (time.perf_counter() - selected_ms) * 1e3
        return decision

    def _select(self, context: DecisionContext, control, lidar) -> np.ndarray:
        if self.selection == "all" or len(context.num_points) == 0:
            return np.ones(len(context.num_points), dtype=bool)
        result = select_objects(
            ego_id=context.vehicle_id,
            objects=context.objects,
            viewers=context.viewers,
            occluders=context.occluders,
            config=control,
            lidar=lidar,
        )
        return result.keep

    def _optimise(self, context, control, rng, shaped, decision, *, keep_alive_count: int = 0) -> None:
        indices = np.flatnonzero(shaped)
        budget = context.latency_budget()
        budget = dataclasses.replace(budget, fixed_bytes=budget.fixed_bytes + keep_alive_count * KEEP_ALIVE_BYTES)
        initial = None
        if context.previous_log2_rf is not None:
            previous = np.asarray(context.previous_log2_rf, dtype=np.float64)[indices]
            initial = np.where(np.isnan(previous), control.initial_log2_rf, previous)
        result = optimise_rf(
            num_points=context.num_points[indices],
            budget=budget,
            rates=context.rates,
            profile=self.profile_for(context),
            config=control,
            rng=rng,
            initial_log2_rf=initial,
            initial_lambda=context.previous_lambda,
        )
        for slot, index in enumerate(indices):
            decision.codecs[index] = f"vae-{result.precisions[slot]}"
            decision.rfs[index] = int(result.rfs[slot])
            decision.log2_rf[index] = result.log2_rf[slot]
        decision.final_lambda = result.final_lambda
        decision.predicted_p = result.predicted_p


class AdaMap(AdaMapFamily):
    """Graph-based selection, then the RFs by approximated gradient descent."""


class AdaMapLite(AdaMapFamily):
    """Every object at the maximum RF 64: the smallest latents, no optimisation."""

    name, selection, rf = "adamap-lite", "all", 64


class AdaMapReuse(AdaMapFamily):
    """AdaMap reusing what the map holds: nothing for an object the map tracks well with a good
    shape, a keep-alive row (map id and measurement) for any other with a good shape in the map,
    a descriptor with a latent at the cheapest level for the rest."""

    name, reuse, rf = "adamap-reuse", True, "cheapest"


class NoSelect(AdaMapFamily):
    """Ablation: the RF optimiser on every detected object, no selection."""

    name, selection = "no-select", "all"


class NoAdapt(AdaMapFamily):
    """Ablation: selection, then always RF 4 (the largest latents)."""

    name, rf = "no-adapt", 4


class NoRepresent(AdaMapFamily):
    """Ablation: selection, then raw points compressed with zstd instead of VAE latents."""

    name, codec = "no-represent", "zstd"


class NoTrack(AdaMapFamily):
    """Ablation: AdaMap's decisions; the vehicle localizes with the detector alone."""

    name, localization = "no-track", "detector"
