"""End to end: the real processes started through the CLI, checked through their run folder."""

import json
import subprocess
import sys

import pytest

from adamap.records import read_jsonl, read_records

pytestmark = pytest.mark.slow

CAVS, FRAMES = 6, 10  # 10 frames: one machine-speed probe


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    result = subprocess.run(
        [sys.executable, "-m", "launch", "fleet", "up", "--cavs", str(CAVS), "--frames", str(FRAMES),
         "--vehicles-per-process", "3", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    return folder


def test_every_cav_and_frame_has_a_record(run_dir):
    records = read_records(run_dir)
    assert {(r.vehicle_id, r.frame) for r in records} == {(v, f) for v in range(CAVS) for f in range(FRAMES)}
    assert len(records) == CAVS * FRAMES


def test_latency_is_the_sum_of_its_parts(run_dir):
    for r in read_records(run_dir):
        assert r.total_ms == pytest.approx(r.vehicle_ms + r.transmission_ms + r.edge_queue_ms + r.edge_ms)
        assert r.vehicle_ms == pytest.approx(r.vehicle_parts_ms["compute_ms"])
        assert r.transmission_ms == pytest.approx(sum(r.transmission_parts_ms.values()))
        assert r.vehicle_ms > 0 and r.transmission_ms > 0 and r.edge_ms > 0


def test_bytes_are_the_encoded_reports(run_dir):
    sent = {}
    for path in run_dir.glob("vehicle-diagnostics-*.jsonl"):
        for row in read_jsonl(path):
            sent[(row["vehicle_id"], row["frame"])] = row["size_bytes"]
    emulated = {(row["vehicle_id"], row["frame"]): row["size_bytes"] for row in read_jsonl(run_dir / "emulator-messages.jsonl")}
    records = {(r.vehicle_id, r.frame): r.size_bytes for r in read_records(run_dir)}
    assert records == sent == emulated


def test_run_folder_has_config_summary_and_quality(run_dir):
    assert "[fleet]" in (run_dir / "config.toml").read_text()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["records"] == CAVS * FRAMES and summary["interrupted"] is False
    assert all(code == 0 for code in summary["processes"].values()), summary["processes"]
    speed = summary["machine_speed_ms"]
    assert speed["before"] > 0 and speed["after"] > 0
    assert len(speed["during"]) == 1 and speed["during"][0] > 0 and speed["during_median"] == speed["during"][0]
    quality = read_jsonl(run_dir / "quality.jsonl")
    assert len(quality) == FRAMES and all(0.0 <= q["completeness"] <= 1.0 for q in quality)
    shapes = [q for q in quality if "shapes_scored" in q]  # every 10th frame: the map's shapes against the true surfaces
    assert [q["frame"] for q in shapes] == [9] and shapes[0]["shapes_scored"] > 0
    assert 0.0 < shapes[0]["shape_cd_l1_true_box_m_mean"] < 1.0
    assert summary["map_shape_cd_m_mean"] == pytest.approx(shapes[0]["shape_cd_l1_m_mean"])
    assert not (run_dir / "refused.jsonl").exists() or not read_jsonl(run_dir / "refused.jsonl")
