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


def _bytes(systems: dict, name: str, key: str = "bytes_per_cav_frame_mean") -> float | None:
    return (systems.get(name) or {}).get(key)


def ratio_check(systems: dict, *, big: str, small: str, factor: float, payload_only: bool = False, where: str = "") -> Check:
    """`big`'s bytes per CAV-frame over `small`'s at least `factor`; with `payload_only`, only the
    point-cloud payload (shapes and area points, not headers and boxes), as the paper's
    transmission sizes count. `where` names the point when it is not the base point."""
    key, what = ("shape_bytes_per_cav_frame_mean", "shape bytes") if payload_only else ("bytes_per_cav_frame_mean", "transmission")
    ratio = _ratio(_bytes(systems, big, key), _bytes(systems, small, key))
    return Check(name=f"{what}: {small} vs {big}{f' ({where})' if where else ''}",
                 target=f"{big} / {small} ≥ {factor:g}x ({what} per CAV-frame)",
                 computed="-" if ratio is None else f"{ratio:.1f}x", passed=None if ratio is None else ratio >= factor)


def latency_checks(adamap: dict, where: str) -> list[Check]:
    """AdaMap's two latency targets on its METRICS at one point (`where` names the point)."""
    within = adamap.get("within_h")
    mean = (adamap.get("latency_ms") or {}).get("mean")
    return [
        Check(name=f"AdaMap within H ({where})", target="≥ 99 % of CAV-frames within 100 ms",
              computed="-" if within is None else f"{100 * within:.2f} %", passed=None if within is None else within >= 0.99),
        Check(name=f"AdaMap mean latency ({where})", target="≤ 70 ms",
              computed="-" if mean is None else f"{mean:.1f} ms", passed=None if mean is None else mean <= 70.0),
    ]


SCENARIO_SWEEPS = {"cavs": "{x} CAVs", "distance": "BS moved {offset}", "seed": "seed {x}"}
"""The sweeps that change the scenario rather than AdaMap's resources or budget: the targets
must hold at each of their points, not at the base point only."""

TRANSMISSION_TARGETS = (("vips", "adamap", 10.0), ("where2comm", "adamap", 50.0), ("adamap", "adamap-reuse", 20.0))
"""(big, small, factor): `big` sends at least `factor` times the bytes of `small` per CAV-frame."""


def transmission_checks(systems: dict, *, where: str = "", present_only: bool = False) -> list[Check]:
    """The transmission targets (`TRANSMISSION_TARGETS`) on the METRICS of one point; with
    `present_only`, only those whose two systems ran there (a sweep runs some systems only)."""
    return [ratio_check(systems, big=big, small=small, factor=factor, where=where)
            for big, small, factor in TRANSMISSION_TARGETS
            if not present_only or (big in systems and small in systems)]


def scenario_checks(sweeps: dict, *, base_cavs: int, base_seed: int) -> list[Check]:
    """`latency_checks` and the `transmission_checks` of the systems that ran, at every point of
    the scenario sweeps but the base point itself."""
    found = []
    for sweep, label in SCENARIO_SWEEPS.items():
        for row in sweeps.get(sweep, []):
            offset = row.get("bs_offset_m")
            base = {"cavs": row["x"] == base_cavs, "seed": row["x"] == base_seed, "distance": offset is None or not any(offset)}
            if "adamap" not in row["systems"] or base[sweep]:
                continue
            where = label.format(x=row["x"], offset="({:g}, {:g}) m".format(*offset) if offset else "")
            found += latency_checks(row["systems"]["adamap"], where)
            found += transmission_checks(row["systems"], where=where, present_only=True)
    return found


def checks(systems: dict, *, cavs: int, bandwidth_hz: float, sweeps: dict | None = None, base_seed: int = 0) -> list[Check]:
    """The targets on the base point's systems (`cavs` and `bandwidth_hz` say where it was run),
    then the latency and transmission targets at the other points of the scenario sweeps (`scenario_checks`)."""
    where = f"{cavs} CAVs, {bandwidth_hz / 1e3:g} kHz"
    return [
        *latency_checks(systems.get("adamap") or {}, where),
        *transmission_checks(systems),
        ratio_check(systems, big="adamap", small="adamap-reuse", factor=20.0, payload_only=True),
        *scenario_checks(sweeps or {}, base_cavs=cavs, base_seed=base_seed),
    ]


def as_dicts(items: list[Check]) -> list[dict]:
    return [asdict(item) for item in items]
