"""The paper's own numbers (AdaMap, SEC '23), typed in as reference constants.

They are only ever shown beside our measured figures, labelled "paper"; nothing is computed
from them. The paper's reconstruction "loss" has no stated unit: it is quoted beside our CD in
metres, never as equal.
"""

from __future__ import annotations

TABLE1_LOCALIZATION = {
    "tracking": {"error_m": (0.12, 0.16), "time_ms": (0.73, 0.71)},
    "detection": {"error_m": (0.07, 0.04), "time_ms": (26.41, 4.73)},
    "hybrid": {"error_m": (0.09, 0.05), "time_ms": (1.02, 0.98)},
}
"""Table 1: localization error (m) and inference time (ms), mean +- std, by method."""

TABLE2_LOSS_PER_RF = {4: (0.26, 0.1), 8: (0.32, 0.1), 16: (0.38, 0.3), 32: (0.46, 0.3), 64: (0.48, 0.4)}
"""Table 2: reconstruction loss (no unit given) mean +- std, by RF."""

TABLE3_MODULE_MS = {
    "object localization": (0.061, 0.023),
    "representation": (1.72, 0.53),
    "perspective transformation": (0.006, 0.012),
    "object matching": (0.014, 0.023),
}
"""Table 3: computation time of the data-plane modules, ms, mean +- std."""

OVERALL = {
    "adamap_latency_ms_mean": 70.0,
    "adamap_within_100ms": 0.894,
    "adamap_loss_mean": 0.37,
    "adamap_loss_p95": 0.63,
    "vips_latency_s": (0.42, 1.5),
    "where2comm_latency_s": (2.12, 2.4),
    "latency_reduction_vs_vips": 9.8,
    "latency_reduction_vs_where2comm": 49.0,
}
"""Sec. 6.1 at 150 CAVs and 200 kHz: latency (mean, share within H), loss, baselines' latency
mean +- std in seconds, and AdaMap's mean-latency reduction factors."""

SELECTION = {"selected_share": 0.236, "rf64_share": 0.0055, "rf32_share": 0.209}
"""Sec. 6.1: share of the detected objects AdaMap selects, and of its RFs at 64 and 32."""

SCALABILITY = {"adamap_50_cavs_latency_ms_mean": 27.1, "adamap_50_cavs_rf4_share": 0.986,
               "loss_reduction_50_vs_150": 0.238}
"""Sec. 6.2: AdaMap at 50 CAVs, and its loss reduction against 150 CAVs."""

PARETO = {"lowest_p99_ms": 57.7, "loss_at_lowest_p99": 0.49, "lowest_loss": 0.29, "p99_ms_at_lowest_loss": 298.0,
          "p99_ms_200khz": 138.0, "p99_ms_300khz": 102.0, "loss_200_and_300khz": 0.36}
"""Sec. 6.2: the ends of the Pareto boundary (varying H), and p99 at 200 / 300 kHz."""

TRANSMISSION = {"adamap_reduction_vs_vips": 0.897, "adamap_reduction_vs_where2comm": 0.9812,
                "reuse_reduction_vs_adamap": 0.981, "reuse_reduction_vs_vips": 0.978,
                "reuse_reduction_vs_where2comm": 0.9995}
"""Sec. 6.2: reduction of the transmission size (1 - ours / theirs)."""

BANDWIDTH = {"vips_latency_reduction_300khz": 0.253, "where2comm_latency_reduction_300khz": 0.501,
             "adamap_loss_reduction_300khz": 0.232, "adamap_rf_mean_200khz": 13.5, "adamap_rf_mean_300khz": 9.1}
"""Sec. 6.3: what 100 kHz more bandwidth buys."""

DATA_PLANE = {"hybrid_error_m_p95": 0.19, "hybrid_time_reduction_vs_detection": 0.961,
              "hybrid_extra_error_m": 0.02}
"""Sec. 6.4: the hybrid localizer against detection alone."""

ABLATION = {"no_represent_latency_factor": 4.63}
"""Sec. 6.5: No_Represent's mean latency against AdaMap's."""
