"""`adamap channel plot` and `adamap bench channel` through typer."""

import json

import typer
from typer.testing import CliRunner

from launch.cmd_channel import register


def _app():
    app, bench, channel = typer.Typer(), typer.Typer(), typer.Typer()
    app.add_typer(bench, name="bench")
    app.add_typer(channel, name="channel")
    register(app, bench, channel)
    return app


def test_plot_writes_pngs(tmp_path):
    result = CliRunner().invoke(_app(), ["channel", "plot", "--out", str(tmp_path), "--bandwidth-khz", "300"])
    assert result.exit_code == 0, result.output
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["channel_moving_ue.png", "channel_pathloss.png", "channel_rate.png"]
    assert all((tmp_path / name).read_bytes()[:4] == b"\x89PNG" for name in pngs)


def test_bench_json_reports_measured_figures():
    result = CliRunner().invoke(_app(), ["bench", "channel", "--json", "--ues", "6", "--messages", "2"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    assert figures["deliveries"] == 6 * 2 * 3
    assert figures["delay_ms"]["1kB"]["p50"] < figures["delay_ms"]["10kB"]["p50"] < figures["delay_ms"]["50kB"]["p50"]
    assert 0 < figures["rate_bps"]["p10"] <= figures["rate_bps"]["p90"] <= 7.4063 * 200e3
    assert figures["cost_us"]["p50"] > 0
    for name, phases in (("emulator", "independent"), ("emulator_synchronous", "synchronous")):
        assert figures[name]["phases"] == phases and figures[name]["messages_sent"] == 6 * 50  # 5 s at 10 Hz
        assert figures[name]["overhead_ms"]["min"] >= -0.5


def test_bad_values_are_refused():
    for args in (["bench", "channel", "--ues", "0"], ["bench", "channel", "--bandwidth-khz", "-5"],
                 ["bench", "channel", "--ue-phases", "sundial"]):
        result = CliRunner().invoke(_app(), args)
        assert result.exit_code != 0 and "Invalid value" in result.output
