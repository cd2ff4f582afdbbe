"""`adamap view`: replay of a tiny run folder into an .rrd, and refusals of bad arguments."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from adamap.records import RECORDS, LatencyRecord
from adamap.viewer import MAP_UPDATES, MapState, MapUpdateLog
from adamap.viewer.readback import latest, recording_rows
from adamap.viewer.synthetic import synthetic_run
from launch import cmd_viewer


@pytest.fixture
def app():
    app = typer.Typer()
    cmd_viewer.register(app)

    @app.command("noop")
    def noop() -> None:  # a second command, so that `view` is a subcommand as in the real CLI
        """Nothing."""

    return app


def _run_folder(path, run):
    path.mkdir()
    with MapUpdateLog(path / MAP_UPDATES) as log:
        for frame in run:
            log.append(frame.update.encode())
    with open(path / RECORDS, "w") as f:
        for frame in run:
            for state in frame.update.vehicles:
                record = LatencyRecord(frame=frame.update.frame, vehicle_id=state.vehicle_id, policy="adamap",
                                       vehicle_ms=20.0, size_bytes=state.size_bytes, transmission_ms=state.transmission_ms,
                                       edge_queue_ms=0.0, edge_ms=state.edge_ms, total_ms=20.0 + state.transmission_ms + state.edge_ms,
                                       lost=False, objects_detected=3, objects_sent=2, objects_with_latent=2)
                f.write(json.dumps(record.__dict__) + "\n")
    return path


def test_replay_writes_the_same_entities(tmp_path, app):
    run = synthetic_run(frames=5, cars=8, cavs=3)
    folder = _run_folder(tmp_path / "run", run)
    out, png = tmp_path / "replay.rrd", tmp_path / "map.png"
    result = CliRunner().invoke(app, ["view", "--replay", str(folder), "--out", str(out), "--png", str(png)])
    assert result.exit_code == 0, result.output
    assert "5 map updates" in result.output and "latency records" in result.output
    rows = recording_rows(out)
    state = MapState()
    for frame in run:
        state.apply(frame.update)
    for object_id, obj in state.objects.items():
        assert latest(rows, f"/world/objects/{object_id}", "Boxes3D:centers")[0] == pytest.approx(list(obj.center_m), abs=1e-4)
    for frame in run:
        for object_id in frame.update.removed:
            assert rows[f"/world/objects/{object_id}"][-1].get("Clear:is_recursive") == [True]
    for vehicle_id in state.vehicles:
        assert f"/world/cavs/{vehicle_id}" in rows
        series = [r for r in rows[f"/metrics/latency_ms/{vehicle_id}"] if r.get("Scalars:scalars")]
        assert len(series) == len(run)  # from the records only, not twice
    assert png.stat().st_size > 10_000


def test_replay_of_records_only(tmp_path, app):
    run = synthetic_run(frames=3)
    folder = _run_folder(tmp_path / "run", run)
    (folder / MAP_UPDATES).unlink()
    out = tmp_path / "replay.rrd"
    result = CliRunner().invoke(app, ["view", "--replay", str(folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = recording_rows(out)
    assert all(f"/metrics/latency_ms/{v.vehicle_id}" in rows for v in run[-1].update.vehicles)
    assert not any(path.startswith("/world/objects/") for path in rows)


@pytest.mark.parametrize("args, message", [
    (["view"], "exactly one of"),
    (["view", "--spawn", "--serve", "--connect", "tcp/127.0.0.1:1"], "exactly one of"),
    (["view", "--save", "x.rrd"], "--connect"),
    (["view", "--save", "x.txt", "--connect", "tcp/127.0.0.1:1"], ".rrd"),
    (["view", "--replay", "nowhere"], "--out"),
    (["view", "--replay", "nowhere", "--out", "x.rrd"], "not a folder"),
    (["view", "--replay", "RUN", "--out", "x.rrd", "--spawn"], "leave out"),
    (["view", "--out", "x.rrd"], "--replay"),
])
def test_bad_arguments_exit_non_zero_with_a_message(tmp_path, app, args, message):
    result = CliRunner().invoke(app, args)
    assert result.exit_code != 0
    assert message in result.output


def test_replay_of_a_folder_that_is_not_a_run(tmp_path, app):
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(app, ["view", "--replay", str(tmp_path / "empty"), "--out", str(tmp_path / "x.rrd")])
    assert result.exit_code != 0 and "run folder" in result.output
