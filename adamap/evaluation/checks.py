"""The evaluation's targets, computed from results.json's figures: pass or fail, never asserted."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class Check:
    """One target: what it asks, the figure we computed, and whether it holds (None: not computable)."""

    name: str
    target: str
    computed: str
    passed: bool | None


def _ratio(numerator, denominator) -> float | None:
    if numerator is None or denominator is None or denominator <= 0:
        return None
    return numerator / denominator


def _bytes(systems: dict, name: str) -> float | None:
    return (systems.get(name) or {}).get("bytes_per_cav_frame_mean")


def ratio_check(systems: dict, *, big: str, small: str, factor: float) -> Check:
    ratio = _ratio(_bytes(systems, big), _bytes(systems, small))
    return Check(name=f"transmission: {small} vs {big}", target=f"{big} / {small} ≥ {factor:g}x (bytes per CAV-frame)",
                 computed="-" if ratio is None else f"{ratio:.1f}x", passed=None if ratio is None else ratio >= factor)


def checks(systems: dict, *, cavs: int, bandwidth_hz: float) -> list[Check]:
    """The targets on the base point's systems (`cavs` and `bandwidth_hz` say where it was run)."""
    where = f"{cavs} CAVs, {bandwidth_hz / 1e3:g} kHz"
    adamap = systems.get("adamap") or {}
    within = adamap.get("within_h")
    mean = (adamap.get("latency_ms") or {}).get("mean")
    return [
        Check(name=f"AdaMap within H ({where})", target="≥ 99 % of CAV-frames within 100 ms",
              computed="-" if within is None else f"{100 * within:.1f} %", passed=None if within is None else within >= 0.99),
        Check(name=f"AdaMap mean latency ({where})", target="≤ 70 ms",
              computed="-" if mean is None else f"{mean:.1f} ms", passed=None if mean is None else mean <= 70.0),
        ratio_check(systems, big="vips", small="adamap", factor=10.0),
        ratio_check(systems, big="where2comm", small="adamap", factor=50.0),
        ratio_check(systems, big="adamap", small="adamap-reuse", factor=20.0),
    ]


def as_dicts(items: list[Check]) -> list[dict]:
    return [asdict(item) for item in items]
