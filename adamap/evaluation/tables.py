"""The report's tables, as (headers, rows) of strings, computed from the runs and benches."""

from __future__ import annotations

import numpy as np

from adamap.evaluation import paper

Table = tuple[list[str], list[list[str]]]


def fmt(value, digits: int = 1, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{unit}"


def pm(values, digits: int = 2) -> str:
    """'mean +- std' of `values` (finite ones), or '-'."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return f"{values.mean():.{digits}f} ± {values.std():.{digits}f}" if values.size else "-"


def pct(value) -> str:
    return fmt(100 * value, 1, " %") if value is not None else "-"


PAPER_SYSTEM = {
    "adamap": f"mean {paper.OVERALL['adamap_latency_ms_mean']:g} ms, {100 * paper.OVERALL['adamap_within_100ms']:.1f} % ≤ 100 ms,"
              f" loss {paper.OVERALL['adamap_loss_mean']} (p95 {paper.OVERALL['adamap_loss_p95']})",
    "vips": "latency {:g} ± {:g} s".format(*paper.OVERALL["vips_latency_s"]),
    "where2comm": "latency {:g} ± {:g} s".format(*paper.OVERALL["where2comm_latency_s"]),
    "no-represent": f"{paper.ABLATION['no_represent_latency_factor']}x AdaMap's mean latency",
}


def systems_table(metrics: dict[str, dict]) -> Table:
    """Every system at the base point: latency, share within H, bytes, selection, RF, loss, map."""
    headers = ["system", "mean ms", "p50 ms", "p90 ms", "p99 ms", "within H", "B / CAV-frame", "shape B / CAV-frame",
               "selected", "mean RF", "CD mean m", "CD p95 m", "map shape CD m", "map completeness", "lost", "paper"]
    rows = []
    for name, m in metrics.items():
        lat = m["latency_ms"] or {}
        rows.append([name, fmt(lat.get("mean")), fmt(lat.get("p50")), fmt(lat.get("p90")), fmt(lat.get("p99")),
                     pct(m["within_h"]), fmt(m["bytes_per_cav_frame_mean"], 0), fmt(m.get("shape_bytes_per_cav_frame_mean"), 0),
                     pct(m["selected_share"]), fmt(m.get("rf_mean"), 1), fmt(m["loss"]["cd_m_mean"], 4), fmt(m["loss"]["cd_m_p95"], 4),
                     fmt(m.get("map_shape_cd_m_mean"), 4), pct(m["map_completeness"]), str(m.get("lost", 0)), PAPER_SYSTEM.get(name, "")])
    return headers, rows


def localization_table(bench: dict) -> Table:
    """Table 1: localization error and time of each method, ours beside the paper's."""
    headers = ["method", "error m (mean ± std)", "error m p95", "time ms (mean ± std)", "objects matched",
               "paper error m", "paper time ms"]
    rows = []
    for mode in ("tracking", "detection", "hybrid"):
        ours = bench.get(mode, {"errors_m": [], "time_ms": []})
        errors = np.asarray(ours["errors_m"], dtype=float)
        ref = paper.TABLE1_LOCALIZATION[mode]
        rows.append([mode, pm(errors, 3), fmt(float(np.percentile(errors, 95)) if errors.size else None, 3),
                     pm(ours["time_ms"], 2), str(errors.size), "{} ± {}".format(*ref["error_m"]),
                     "{} ± {}".format(*ref["time_ms"])])
    return headers, rows


def loss_per_rf_table(fleet_cds: dict[int, list[float]], heldout: dict | None) -> Table:
    """Table 2: CD per RF in the fleet runs and on the held-out objects, beside the paper's loss."""
    headers = ["RF", "fleet CD m (mean ± std)", "fleet objects", "held-out CD m mean", "held-out CD m p95", "bytes / object",
               "paper loss (no unit)"]
    levels = (heldout or {}).get("levels", {})
    rows = []
    for rf, ref in paper.TABLE2_LOSS_PER_RF.items():
        level = levels.get(f"rf{rf}_float16", {})
        cds = fleet_cds.get(rf, [])
        rows.append([str(rf), pm(cds, 4), str(len(cds)), fmt(level.get("cd_m_mean"), 4), fmt(level.get("cd_m_p95"), 4),
                     fmt(level.get("bytes_per_object"), 0), "{} ± {}".format(*ref)])
    return headers, rows


MODULES = (
    ("object localization", "localize_ms", "the hybrid localizer (detector or tracker) per scan"),
    ("representation", "encode_ms", "VAE encoding of the selected objects (vehicle)"),
    ("control plane", "control_ms", "selection and RF optimisation (not in the paper's table)"),
    ("perspective transformation", None, "not timed apart: inside localization and encoding"),
    ("object matching", "edge_ms", "edge: decode and predictive matching of the report's batch"),
)


def module_table(times: dict[str, np.ndarray]) -> Table:
    """Table 3: computation time of the data-plane modules, ours per CAV-frame beside the paper's."""
    headers = ["module", "ours ms (mean ± std)", "ours p99 ms", "what we time", "paper ms"]
    rows = []
    for label, key, what in MODULES:
        values = times.get(key, np.zeros(0)) if key else np.zeros(0)
        ref = paper.TABLE3_MODULE_MS.get(label)
        rows.append([label, pm(values, 3), fmt(float(np.percentile(values, 99)) if values.size else None, 3), what,
                     "{} ± {}".format(*ref) if ref else "-"])
    return headers, rows


def sweep_table(sweep: list[dict], *, x_label: str) -> Table:
    """One row per (x, system) of a sweep."""
    headers = [x_label, "system", "CAV-frames", "mean ms", "p99 ms", "within H", "CD mean m", "mean RF", "B / CAV-frame"]
    rows = []
    for entry in sweep:
        for name, m in entry["systems"].items():
            lat = m["latency_ms"] or {}
            rows.append([fmt(entry["x"], 1) if isinstance(entry["x"], float) else str(entry["x"]), name, str(m.get("records", "-")),
                         fmt(lat.get("mean")), fmt(lat.get("p99")), pct(m["within_h"]), fmt(m["loss"]["cd_m_mean"], 4),
                         fmt(m.get("rf_mean"), 1), fmt(m["bytes_per_cav_frame_mean"], 0)])
    return headers, rows
