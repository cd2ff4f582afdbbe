"""Run-folder records: the vehicles' on-board measurements join the edge's records."""

import json

import pytest

from adamap.records import LatencyRecord, join_diagnostics, vehicle_diagnostics


def _record(vehicle_id, frame):
    return LatencyRecord(frame=frame, vehicle_id=vehicle_id, policy="adamap", vehicle_ms=20.0, size_bytes=900,
                         transmission_ms=10.0, edge_queue_ms=1.0, edge_ms=4.0, total_ms=35.0, lost=False,
                         objects_detected=3, objects_sent=2, objects_with_latent=2,
                         vehicle_parts_ms={"compute_ms": 20.0})


def test_stage_times_and_fidelity_come_from_the_vehicle_diagnostics(tmp_path):
    rows = [{"vehicle_id": 1, "frame": 0, "cd_m_mean": 0.12, "parts_ms": {"localize_ms": 8.0, "compute_ms": 20.0}},
            {"vehicle_id": 2, "frame": 0, "cd_m_mean": None}]
    (tmp_path / "vehicle-diagnostics-a.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    records = join_diagnostics([_record(1, 0), _record(2, 0), _record(3, 0)], vehicle_diagnostics(tmp_path))
    assert records[0].cd_m_mean == 0.12 and records[0].vehicle_parts_ms == {"localize_ms": 8.0, "compute_ms": 20.0}
    assert records[1].cd_m_mean is None and records[1].vehicle_parts_ms == {"compute_ms": 20.0}  # kept what it had
    assert records[2].cd_m_mean is None


def test_the_map_shape_cd_is_the_mean_over_the_shapes_scored():
    from adamap.records import summarize

    quality = [{"completeness": 1.0, "position_error_mean_m": 0.2},
               {"completeness": 1.0, "position_error_mean_m": 0.2, "shapes_scored": 3, "shape_cd_l1_m_mean": 0.4,
                "shape_cd_l1_true_box_m_mean": 0.3},
               {"completeness": 1.0, "position_error_mean_m": 0.2, "shapes_scored": 1, "shape_cd_l1_m_mean": 0.8,
                "shape_cd_l1_true_box_m_mean": 0.7}]
    summary = summarize([_record(1, 0)], quality=quality)
    assert summary["map_shape_cd_m_mean"] == pytest.approx(0.5) and summary["map_shape_cd_true_box_m_mean"] == pytest.approx(0.4)
    assert "map_shape_cd_m_mean" not in summarize([_record(1, 0)], quality=quality[:1])
