"""The report's figures, drawn with matplotlib (Agg) from series computed out of the runs.

Every function takes measured series and a path, writes one PNG and returns the path. The
paper's numbers, where it states them, are drawn or written on the figure labelled "paper".
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

DPI = 80


def _save(fig, path: Path, *, bottom: float = 0.13) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.subplots_adjust(left=0.12, right=0.97, top=0.95, bottom=bottom, wspace=0.3)  # fixed margins: tight_layout is slow
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _log(ax, axis: str = "y") -> None:
    """Log scale without minor tick labels (they cost most of the drawing time)."""
    getattr(ax, f"set_{axis}scale")("log")
    getattr(ax, f"{axis}axis").set_minor_formatter(NullFormatter())


def _note(ax, text: str) -> None:
    ax.text(0.02, 0.98, text, transform=ax.transAxes, va="top", ha="left", fontsize=8,
            bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.85, "edgecolor": "grey"})


def _cdf(ax, values: np.ndarray, label: str) -> None:
    values = np.sort(np.asarray(values, dtype=float))
    if not values.size:
        return
    shown = np.where(np.isfinite(values), values, np.nan)
    ax.step(shown, np.arange(1, len(values) + 1) / len(values), where="post", label=label)


def latency_cdf(latencies: dict[str, np.ndarray], *, budget_ms: float, paper_note: str, path: Path) -> Path:
    """CDF of the end-to-end latency of every CAV-frame, per system (lost reports never arrive)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, values in latencies.items():
        _cdf(ax, values, name)
    ax.axvline(budget_ms, color="k", ls="--", lw=0.8, label=f"H = {budget_ms:g} ms")
    _log(ax, "x")
    ax.set_xlabel("end-to-end latency (ms)")
    ax.set_ylabel("cumulative probability")
    ax.legend(fontsize=7, loc="lower right")
    _note(ax, paper_note)
    return _save(fig, path)


def loss_cdf(losses: dict[str, np.ndarray], *, paper_note: str, path: Path) -> Path:
    """CDF of the per-CAV-frame mean reconstruction CD (m), per system; lossless codecs sit at 0."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, values in losses.items():
        _cdf(ax, values, name)
    ax.set_xlabel("reconstruction CD-L1 per CAV-frame (m)")
    ax.set_ylabel("cumulative probability")
    ax.legend(fontsize=7, loc="lower right")
    _note(ax, paper_note)
    return _save(fig, path)


def selection_over_frames(shares: dict[int, float | None], *, paper_share: float, path: Path) -> Path:
    """AdaMap's selected share of the detected objects, per frame."""
    frames = [f for f, s in shares.items() if s is not None]
    values = [100 * shares[f] for f in frames]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(frames, values, marker=".", label="ours")
    if values:
        ax.axhline(np.mean(values), color="C0", ls=":", label=f"ours mean {np.mean(values):.1f} %")
    ax.axhline(100 * paper_share, color="C3", ls="--", label=f"paper mean {100 * paper_share:.1f} %")
    ax.set_xlabel("frame")
    ax.set_ylabel("selected objects (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    return _save(fig, path)


def rf_over_frames(counts: dict[int, dict[str, int]], *, paper_note: str, path: Path) -> Path:
    """Share of the latents sent at each RF, per frame (stacked)."""
    frames = list(counts)
    rfs = sorted({k for c in counts.values() for k in c if k.isdigit()}, key=int)
    totals = np.array([sum(counts[f].get(rf, 0) for rf in rfs) for f in frames], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    bottom = np.zeros(len(frames))
    for rf in rfs:
        share = np.array([counts[f].get(rf, 0) for f in frames], dtype=float) / np.maximum(totals, 1)
        ax.bar(frames, 100 * share, bottom=100 * bottom, label=f"RF {rf}", width=0.9)
        bottom += share
    ax.set_xlabel("frame")
    ax.set_ylabel("latents at each RF (%)")
    ax.legend(fontsize=7, ncol=5, loc="lower right")
    _note(ax, paper_note)
    return _save(fig, path)


def sweep_lines(xs: list, series: dict[str, list], *, xlabel: str, ylabel: str, path: Path, paper_note: str = "",
                log_y: bool = False, budget_ms: float | None = None) -> Path:
    """One line per system of a figure against a swept value (None values are skipped)."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for name, ys in series.items():
        points = [(x, y) for x, y in zip(xs, ys) if y is not None and np.isfinite(y)]
        if points:
            ax.plot(*zip(*points), marker="o", label=name)
    if budget_ms is not None:
        ax.axhline(budget_ms, color="k", ls="--", lw=0.8, label=f"H = {budget_ms:g} ms")
    if log_y:
        _log(ax)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    if paper_note:
        _note(ax, paper_note)
    return _save(fig, path)


def pareto(points: list[tuple[float, float, float]], *, paper_note: str, path: Path) -> Path:
    """AdaMap's p99 latency against its mean loss, one point per H: (H, p99 ms, loss m)."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    usable = [p for p in points if p[1] is not None and p[2] is not None]
    if usable:
        _, p99, loss = zip(*usable)
        ax.plot(loss, p99, marker="o")
        for h, y, x in usable:
            ax.annotate(f"H={h:g}", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("mean reconstruction CD-L1 (m)")
    ax.set_ylabel("p99 end-to-end latency (ms)")
    _note(ax, paper_note)
    return _save(fig, path)


def transmission_over_frames(bytes_per_frame: dict[str, dict[int, int]], *, paper_note: str, path: Path) -> Path:
    """Total bytes of all CAVs per frame, per system (log scale)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, series in bytes_per_frame.items():
        if series:
            ax.plot(list(series), [max(v, 1) / 1e3 for v in series.values()], label=name)
    _log(ax)
    ax.set_xlabel("frame")
    ax.set_ylabel("transmission of all CAVs per frame (kB)")
    ax.legend(fontsize=7, ncol=2)
    _note(ax, paper_note)
    return _save(fig, path)


def rf_bars(histograms: dict[str, dict], *, xlabel: str, paper_note: str, path: Path) -> Path:
    """Share of latents at each RF, one group of bars per swept value."""
    labels = list(histograms)
    rfs = sorted({k for h in histograms.values() for k in h if str(k).isdigit()}, key=int)
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    width = 0.8 / max(len(labels), 1)
    for i, label in enumerate(labels):
        hist = histograms[label]
        total = sum(hist.get(rf, 0) for rf in rfs) or 1
        ax.bar(np.arange(len(rfs)) + i * width, [100 * hist.get(rf, 0) / total for rf in rfs], width, label=f"{xlabel} {label}")
    ax.set_xticks(np.arange(len(rfs)) + width * (len(labels) - 1) / 2, [f"RF {rf}" for rf in rfs])
    ax.set_ylabel("latents (%)")
    ax.legend(fontsize=7)
    _note(ax, paper_note)
    return _save(fig, path)


def ablation_bars(metrics: dict[str, dict], *, budget_ms: float, paper_note: str, path: Path) -> Path:
    """Mean and p99 latency (log) and mean loss of AdaMap and its ablations."""
    names = list(metrics)
    fig, (left, right) = plt.subplots(1, 2, figsize=(9.0, 3.8))
    x = np.arange(len(names))
    for offset, key in ((-0.2, "mean"), (0.2, "p99")):
        left.bar(x + offset, [(metrics[n]["latency_ms"] or {}).get(key) or np.nan for n in names], 0.4, label=key)
    left.axhline(budget_ms, color="k", ls="--", lw=0.8)
    _log(left)
    left.set_xticks(x, names, rotation=30, fontsize=7)
    left.set_ylabel("latency (ms)")
    left.legend(fontsize=7)
    right.bar(x, [metrics[n]["loss"]["cd_m_mean"] if metrics[n]["loss"]["cd_m_mean"] is not None else np.nan for n in names])
    right.set_xticks(x, names, rotation=30, fontsize=7)
    right.set_ylabel("mean reconstruction CD-L1 (m)")
    _note(left, paper_note)
    return _save(fig, path, bottom=0.28)


def localization_cdf(errors: dict[str, np.ndarray], *, paper_note: str, path: Path) -> Path:
    """CDF of the localization error (m) of each method against the ground truth."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for name, values in errors.items():
        _cdf(ax, values, name)
    ax.set_xlabel("localization error (m)")
    ax.set_ylabel("cumulative probability")
    ax.legend(fontsize=7, loc="lower right")
    _note(ax, paper_note)
    return _save(fig, path)
