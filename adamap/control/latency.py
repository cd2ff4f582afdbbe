"""The paper's latency model L_i of one CAV's report, sampled over the predicted channel.

    L_i = B_i + sum_k a_k (c_v(r_k) / R_v + d(r_k) / R_w + c_e(r_k) / R_e)

c_v / R_v is the profiled encode time (per object, scaled by the vehicle's slowdown), d(r) the
descriptor's bytes on the wire (a fixed part plus the latent), R_w the sampled uplink rate,
c_e / R_e the profiled decode time times the sampled edge slowdown, and B_i the aggregated other
latency of the report (localization, selection, scheduling access, backhaul, edge matching).
The report's header and any descriptors without a latent (box only) are bytes that every sample
pays. Since L is a sum, a report's latency only needs its totals: bytes, encode and decode ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.control.profile_model import ProfileModel
from adamap.control.rate import RateSamples

HEADER_BYTES = 61
"""About what a `VehicleReport` costs on the wire without objects, with its ego pose and velocity
and a sensing stamp of 2^32 ns or more (measured in tests/test_schema.py); 38 bytes less when it
leaves them to dead reckoning, which the optimiser does not count on (it decides before the
report is built)."""
DESCRIPTOR_BYTES = 70
"""About what an `ObjectDescriptor` costs on the wire without its shape bytes."""


@dataclass
class LatencyBudget:
    """The parts of L_i that do not depend on the RFs.

    other_ms: B_i, milliseconds; header_bytes: the report without objects; descriptor_bytes:
    one descriptor without its shape; fixed_bytes: further bytes of the report (e.g. box-only
    descriptors); vehicle_slowdown: 1 / relative R_v (1 = the profile's machine).
    """

    other_ms: float = 10.0
    header_bytes: int = HEADER_BYTES
    descriptor_bytes: int = DESCRIPTOR_BYTES
    fixed_bytes: int = 0
    vehicle_slowdown: float = 1.0


def report_latency_ms(
    *, total_bytes, encode_ms, decode_ms, budget: LatencyBudget, rates: RateSamples
) -> np.ndarray:
    """Sampled L_i for reports with these totals: (..., S) for totals of shape (...)."""
    total_bytes = np.asarray(total_bytes, dtype=np.float64)[..., None]
    encode_ms = np.asarray(encode_ms, dtype=np.float64)[..., None]
    decode_ms = np.asarray(decode_ms, dtype=np.float64)[..., None]
    ms_per_byte = 8000.0 / rates.wireless_bps
    return (
        budget.other_ms
        + encode_ms * budget.vehicle_slowdown
        + (total_bytes + budget.header_bytes + budget.fixed_bytes) * ms_per_byte
        + decode_ms * rates.edge_slowdown
    )


def latency_at_levels_ms(model: ProfileModel, levels: np.ndarray, budget: LatencyBudget, rates: RateSamples) -> np.ndarray:
    """(S,) sampled L_i of a report whose objects use ladder rungs `levels` (K,)."""
    levels = np.asarray(levels, dtype=np.int64)
    return report_latency_ms(
        total_bytes=(model.latent_bytes[levels] + budget.descriptor_bytes).sum(),
        encode_ms=model.encode_ms[levels].sum(),
        decode_ms=model.decode_ms[levels].sum(),
        budget=budget,
        rates=rates,
    )


def predicted_edge_ms(model: ProfileModel, levels: np.ndarray) -> float:
    """The profile's decode time of a report (what `RatePredictor.observe_edge` compares with)."""
    return float(model.decode_ms[np.asarray(levels, dtype=np.int64)].sum())
