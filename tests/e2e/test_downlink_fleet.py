"""End to end with the emulated downlink: the vehicles get the edge's map updates through the
emulator's per-cell broadcasts, and decide on what has come through by each frame."""

import subprocess
import sys

import pytest

from adamap.records import read_jsonl, read_records

pytestmark = pytest.mark.slow

CAVS, FRAMES = 6, 8


def test_a_lockstep_fleet_runs_on_the_emulated_downlink(tmp_path, vae_config):
    config = vae_config(cavs=CAVS, frames=FRAMES, extra="[channel]\ndownlink = true\n")
    out = tmp_path / "runs"
    result = subprocess.run(
        [sys.executable, "-m", "launch", "fleet", "up", "--config", config, "--vehicles-per-process", "3", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    assert len(read_records(folder)) == CAVS * FRAMES
    casts = list(read_jsonl(folder / "emulator-downlink.jsonl"))
    assert {row["frame"] for row in casts} == set(range(FRAMES))  # every frame's update (and the first snapshot), in the one cell
    assert all(row["vehicles"] == CAVS and not row["lost"] and row["delay_ms"] > 0 for row in casts)
    logs = "".join(p.read_text() for p in folder.glob("vehicles-*.log"))
    assert "no map update of frame" not in logs  # each frame's update arrived through the downlink
