"""Run-folder records: the vehicles' on-board measurements join the edge's records."""

import json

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
