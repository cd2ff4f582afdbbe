"""The evaluation's metric, plan, resume and report logic on small synthetic run folders."""

import json

import numpy as np
import pytest

from adamap import config as configs
from adamap.evaluation import PRESETS, Overrides, evaluate
from adamap.evaluation import metrics as m
from adamap.evaluation.checks import checks
from adamap.evaluation.plan import make_plan
from adamap.evaluation.presets import ALL_SYSTEMS, Preset, scenario_of
from adamap.evaluation.runs import ensure_run, is_complete
from adamap.records import CONFIG, SUMMARY, JsonLines, new_run_dir
from adamap.schema import SCHEMA_VERSION

SIZE = {"adamap": 400, "adamap-lite": 300, "adamap-reuse": 10, "vips": 8000, "where2comm": 40000,
        "no-represent": 6000, "no-select": 900, "no-track": 420, "no-adapt": 1500}


def _record(frame, vehicle_id, policy, *, total_ms, lost=False):
    codec = {"vips": "zstd-float32", "where2comm": "zstd-float32", "no-represent": "zstd-float32"}.get(policy)
    rf_counts = {codec: 3} if codec else {"4": 2, "16": 1}
    return {"frame": frame, "vehicle_id": vehicle_id, "policy": policy, "vehicle_ms": 10.0, "size_bytes": SIZE[policy],
            "shape_bytes": SIZE[policy] // 2,
            "transmission_ms": total_ms - 12.0, "edge_queue_ms": 0.0, "edge_ms": 2.0, "total_ms": total_ms, "lost": lost,
            "objects_detected": 6, "objects_sent": 3, "objects_with_latent": 3, "rf_counts": rf_counts,
            "vehicle_parts_ms": {"localize_ms": 1.0 + vehicle_id, "encode_ms": 2.0, "control_ms": 3.0, "compute_ms": 10.0},
            "transmission_parts_ms": {"transmission_ms": total_ms - 12.0}, "used_tracking": True,
            "a_field_of_a_newer_version": 1}


class FakeFleet:
    """A fleet runner that writes a small, plausible run folder and counts its calls."""

    def __init__(self, interrupted=False, schema_version=SCHEMA_VERSION):
        self.calls = []
        self.interrupted, self.schema_version = interrupted, schema_version

    def __call__(self, config, *, label, quiet=True):
        self.calls.append(config)
        run_dir = new_run_dir(config.fleet.out_dir, label=label)
        configs.save_config(config, run_dir / CONFIG)
        policy = config.fleet.policy
        scale = 200e3 / config.channel.bandwidth_hz
        with JsonLines(run_dir / "records.jsonl") as records, JsonLines(run_dir / "vehicle-diagnostics-vehicles-0.jsonl") as diag, \
                JsonLines(run_dir / "quality.jsonl") as quality:
            for frame in range(config.fleet.frames):
                for vid in range(config.fleet.cavs):
                    total = (20.0 + 10 * vid + frame) * scale * SIZE[policy] / 400
                    records.write(_record(frame, vid, policy, total_ms=total, lost=(vid == 1 and frame == 0)))
                    diag.write({"frame": frame, "vehicle_id": vid, "cd_m_mean": 0.05 + 0.01 * vid,
                                "cd_m": [0.04, 0.05, 0.06 + 0.01 * vid], "rfs": [4, 4, 16], "size_bytes": SIZE[policy]})
                quality.write({"frame": frame, "completeness": 0.5, "position_error_mean_m": 0.2})
        (run_dir / SUMMARY).write_text(json.dumps({"records": config.fleet.cavs * config.fleet.frames,
                                                   "interrupted": self.interrupted, "schema_version": self.schema_version}))
        return run_dir


def _positions(frame):
    return {vid: (10.0 * vid + frame, 0.0) for vid in range(50)}


TINY = Preset(name="tiny", cavs=2, frames=3, cavs_fractions=(0.5, 1.0), cavs_systems=("adamap",),
              budgets_ms=(50.0,), bandwidth_factors=(1.0, 1.5), bandwidth_systems=("adamap", "vips"),
              bs_offsets_m=((0.0, 0.0), (100.0, 0.0)), distance_systems=("adamap",), seed_offsets=(0, 1),
              seed_systems=("adamap", "adamap-reuse"), distance_bins_m=(0.0, 5.0))


def test_metrics_of_a_run_folder(tmp_path):
    config = configs.replace(configs.AdaMapConfig(), fleet__policy="adamap", fleet__cavs=3, fleet__frames=4,
                             fleet__out_dir=str(tmp_path))
    run = m.load_run(FakeFleet()(config, label="adamap"))
    metrics = m.system_metrics(run)
    assert set(m.METRIC_KEYS) <= set(metrics)
    assert metrics["records"] == 12 and metrics["lost"] == 1
    finite = [r.total_ms for r in run.records if not r.lost]
    assert metrics["latency_ms"]["mean"] == pytest.approx(np.mean(finite))
    assert metrics["within_h"] == pytest.approx(sum(t <= 100 for t in finite) / 12)
    assert metrics["loss"]["cd_m_mean"] == pytest.approx(np.mean([0.05, 0.06, 0.07]))
    assert metrics["rf_mean"] == pytest.approx((4 * 2 + 16) / 3)
    assert metrics["selected_share"] == pytest.approx(0.5) and not metrics["lossless"]
    assert m.object_cds_by_rf(run)[16] == pytest.approx([0.06, 0.07, 0.08] * 4)
    assert np.isinf(m.latencies_ms(run)).sum() == 1
    assert m.bytes_per_frame(run) == {f: 3 * 400 for f in range(4)}
    assert m.distances_m(run, _positions)[:3] == pytest.approx([0.0, 10.0, 20.0])


def test_a_lossless_system_has_zero_loss(tmp_path):
    config = configs.replace(configs.AdaMapConfig(), fleet__policy="vips", fleet__cavs=2, fleet__frames=2,
                             fleet__out_dir=str(tmp_path))
    run = m.load_run(FakeFleet()(config, label="vips"))
    assert m.sends_lossless_shapes(run)
    assert m.system_metrics(run)["loss"] == {"cd_m_mean": 0.0, "cd_m_p95": 0.0}
    assert m.system_metrics(run)["rf_mean"] is None


def test_the_base_point_is_shared_by_every_sweep():
    scenario = scenario_of(PRESETS["paper"], Overrides(), bandwidth_hz=200e3, bs_position_m=(0.0, 0.0), budget_ms=100.0, seed=0)
    plan = make_plan(PRESETS["paper"], scenario)
    assert [x for x, _ in plan.sweeps["cavs"]] == [50, 100, 150]
    assert [x for x, _ in plan.sweeps["bandwidth"]] == [200, 300]
    base = {p.system: p for p in plan.base}
    assert set(base) == set(ALL_SYSTEMS)
    for sweep, x in (("cavs", 150), ("bandwidth", 200), ("budget", 100.0), ("distance", (0.0, 0.0)), ("seed", 0)):
        (points,) = [points for value, points in plan.sweeps[sweep] if value == x]
        assert all(point == base[point.system] for point in points)
    names = [p.name for p in plan.points()]
    # base, CAVs (the four baselines and AdaMap-Reuse at 50 and 100), H, 300 kHz, then the systems of the
    # targets at the two moved BSs and the two other seeds
    assert len(names) == len(set(names)) == 9 + 5 * 2 + 4 + 4 + 4 * 2 + 4 * 2


def test_overrides_move_the_whole_plan():
    overrides = Overrides(cavs=30, frames=5, bandwidth_khz=100, bs_position=(50.0, 0.0), seed=3)
    scenario = scenario_of(PRESETS["paper"], overrides, bandwidth_hz=200e3, bs_position_m=(0.0, 0.0), budget_ms=100.0, seed=0)
    plan = make_plan(PRESETS["paper"], scenario)
    assert [x for x, _ in plan.sweeps["cavs"]] == [10, 20, 30]
    assert [x for x, _ in plan.sweeps["bandwidth"]] == [100, 150]
    assert {p.bs_position_m for _, pts in plan.sweeps["distance"] for p in pts} == {(50.0, 0.0), (150.0, 0.0), (250.0, 0.0)}
    assert [x for x, _ in plan.sweeps["seed"]] == [3, 4, 5]
    assert all(p.frames == 5 and (p.seed == 3 or p in plan.sweeps["seed"][1][1] + plan.sweeps["seed"][2][1]) for p in plan.points())
    config = plan.base[0].config(configs.AdaMapConfig(), out_dir="x")
    assert config.channel.bandwidth_hz == 100e3 and config.town.seed == 3 and config.fleet.cavs == 30


def test_a_complete_point_is_not_run_again(tmp_path):
    scenario = scenario_of(TINY, Overrides(), bandwidth_hz=200e3, bs_position_m=(0.0, 0.0), budget_ms=100.0, seed=0)
    point = make_plan(TINY, scenario).base[0]
    fleet = FakeFleet()
    first, reused = ensure_run(point, base=configs.AdaMapConfig(), runs_dir=tmp_path, runner=fleet)
    assert not reused and len(fleet.calls) == 1
    again, reused = ensure_run(point, base=configs.AdaMapConfig(), runs_dir=tmp_path, runner=fleet)
    assert reused and again == first and len(fleet.calls) == 1
    changed = configs.replace(configs.AdaMapConfig(), control__samples=8)
    _, reused = ensure_run(point, base=changed, runs_dir=tmp_path, runner=fleet)
    assert not reused and len(fleet.calls) == 2


def test_an_interrupted_or_partial_run_is_not_complete(tmp_path):
    config = configs.replace(configs.AdaMapConfig(), fleet__cavs=2, fleet__frames=2, fleet__out_dir=str(tmp_path))
    run_dir = FakeFleet(interrupted=True)(config, label="adamap")
    assert not is_complete(run_dir, config)
    run_dir = FakeFleet()(config, label="adamap")
    assert is_complete(run_dir, config)
    (run_dir / SUMMARY).unlink()
    assert not is_complete(run_dir, config)
    older_wire = FakeFleet(schema_version=SCHEMA_VERSION - 1)(config, label="adamap")  # its reports cost other bytes
    assert not is_complete(older_wire, config)


def test_checks_are_computed_not_asserted():
    systems = {"adamap": {"within_h": 0.995, "latency_ms": {"mean": 71.0}, "bytes_per_cav_frame_mean": 100.0,
                          "shape_bytes_per_cav_frame_mean": 40.0},
               "vips": {"bytes_per_cav_frame_mean": 1500.0}, "where2comm": {"bytes_per_cav_frame_mean": 4000.0},
               "adamap-reuse": {"bytes_per_cav_frame_mean": 4.0, "shape_bytes_per_cav_frame_mean": 2.5}}
    verdicts = [c.passed for c in checks(systems, cavs=150, bandwidth_hz=200e3)]
    assert verdicts == [True, False, True, False, True, False]  # the shape payload only 16x smaller
    systems["adamap-reuse"]["shape_bytes_per_cav_frame_mean"] = None  # records from before it was counted
    assert checks(systems, cavs=150, bandwidth_hz=200e3)[5].passed is None
    assert all(c.passed is None for c in checks({}, cavs=1, bandwidth_hz=1.0))
    good, slow = {"within_h": 0.995, "latency_ms": {"mean": 60.0}}, {"within_h": 0.98, "latency_ms": {"mean": 60.0}}
    sweeps = {"seed": [{"x": 0, "systems": {"adamap": slow}}, {"x": 3, "systems": {"adamap": slow}}],
              "cavs": [{"x": 50, "systems": {"adamap": good}}, {"x": 150, "systems": {"adamap": slow}}],
              "distance": [{"x": 10.0, "bs_offset_m": [0.0, 0.0], "systems": {"adamap": slow}}],
              "bandwidth": [{"x": 300, "systems": {"adamap": slow}}]}
    moved = checks(systems, cavs=150, bandwidth_hz=200e3, sweeps=sweeps, base_seed=0)[6:]  # not the base point again
    assert [(c.name, c.passed) for c in moved] == [
        ("AdaMap within H (50 CAVs)", True), ("AdaMap mean latency (50 CAVs)", True),
        ("AdaMap within H (seed 3)", False), ("AdaMap mean latency (seed 3)", True)]
    # where a scenario point ran the systems a transmission target compares, the target is checked there too
    sweeps["seed"][1]["systems"] = {"adamap": {**good, "bytes_per_cav_frame_mean": 100.0},
                                    "vips": {"bytes_per_cav_frame_mean": 900.0},
                                    "adamap-reuse": {"bytes_per_cav_frame_mean": 4.0}}
    moved = checks(systems, cavs=150, bandwidth_hz=200e3, sweeps=sweeps, base_seed=0)[8:]
    assert [(c.name, c.passed) for c in moved] == [
        ("AdaMap within H (seed 3)", True), ("AdaMap mean latency (seed 3)", True),
        ("transmission: adamap vs vips (seed 3)", False), ("transmission: adamap-reuse vs adamap (seed 3)", True)]


def test_evaluate_writes_results_and_report_keeps_going_and_resumes(tmp_path):
    fleet = FakeFleet()

    def flaky(config, *, label, quiet=True):
        if config.fleet.policy == "vips":
            raise RuntimeError("processes failed at start: edge")
        return fleet(config, label=label, quiet=quiet)

    result = evaluate(TINY, out_dir=tmp_path, runner=flaky, benches=False, positions=_positions, jobs=2)
    assert sorted(result.failed) == sorted(p for p in result.failed if p.startswith("vips")) and len(result.failed) == 2
    results = json.loads(result.results_path.read_text())
    assert set(results["systems"]) == set(ALL_SYSTEMS) - {"vips"}
    assert set(results["sweeps"]) == {"cavs", "budget", "bandwidth", "distance", "seed", "bs_distance"}
    for entries in results["sweeps"].values():
        for entry in entries:
            assert "x" in entry and entry["systems"]
            for metrics in entry["systems"].values():
                assert set(m.METRIC_KEYS) <= set(metrics)
                assert set(metrics["latency_ms"]) >= {"mean", "p50", "p90", "p99"}
    assert [e["x"] for e in results["sweeps"]["bandwidth"]] == [200, 300]
    near, far = results["sweeps"]["distance"]
    assert far["x"] > near["x"]
    # the base point's CAV-frames by distance: CAV 0 is 0-2 m from the BS, CAV 1 10-12 m (`_positions`)
    close, away = results["sweeps"]["bs_distance"]
    assert (close["bin_m"], away["bin_m"]) == ([0.0, 5.0], [5.0, None])
    assert close["x"] == pytest.approx(1.0) and away["x"] == pytest.approx(11.0)
    assert set(close["systems"]) == set(away["systems"]) == {"adamap", "adamap-lite", "where2comm"}  # (vips failed)
    assert all(metrics["records"] == 3 for row in (close, away) for metrics in row["systems"].values())
    html = result.report_path.read_text()
    images = [part.split("'")[0] for part in html.split("<img src='")[1:]]
    assert len(images) >= 10 and all((tmp_path / name).is_file() for name in images)
    assert [e["x"] for e in results["sweeps"]["seed"]] == [0, 1]
    # the six base checks, then AdaMap's two latency targets at 1 CAV, the moved BS and seed 1, and at seed 1
    # AdaMap-Reuse's bytes against AdaMap's (the one transmission target whose systems ran there)
    assert "paper" in html and len(results["checks"]) == 6 + 3 * 2 + 1 and "failed" in html
    assert [c["name"] for c in results["checks"][6::2]] == ["AdaMap within H (1 CAVs)", "AdaMap within H (BS moved (100, 0) m)",
                                                           "AdaMap within H (seed 1)", "transmission: adamap-reuse vs adamap (seed 1)"]
    assert len(fleet.calls) == len(result.computed) == 8 + 1 + 1 + 1 + 1 + 2

    again = evaluate(TINY, out_dir=tmp_path, runner=fleet, benches=False, positions=_positions)
    assert sorted(again.computed) == sorted(result.failed) and len(again.reused) == len(result.computed)
    assert not again.failed and len(fleet.calls) == 16
    assert set(json.loads(again.results_path.read_text())["systems"]) == set(ALL_SYSTEMS)


def test_the_representation_bench_is_benched_afresh_for_other_weights(tmp_path):
    from adamap.evaluation import benches
    from adamap.representation.runtime import DEFAULT_WEIGHTS

    shipped = benches.representation_params(with_emd=False)
    assert shipped == benches.representation_params(with_emd=False, weights=DEFAULT_WEIGHTS)
    other = tmp_path / "vae.npz"
    other.write_bytes(DEFAULT_WEIGHTS.read_bytes() + b"other")
    assert benches.representation_params(with_emd=False, weights=other)["weights"] != shipped["weights"]
    calls = []
    first = benches.cached(tmp_path / "r.json", shipped, lambda: calls.append(1) or {"cd": 1.0})
    again = benches.cached(tmp_path / "r.json", benches.representation_params(with_emd=False, weights=other), lambda: calls.append(2) or {"cd": 2.0})
    assert (first, again, calls) == ({"cd": 1.0}, {"cd": 2.0}, [1, 2])
