"""`bench edge` runs end to end on a small fleet and reports what it measured."""

import json

from typer.testing import CliRunner


def test_bench_edge_command_prints_measured_json():
    import typer

    from launch import cmd_mapping

    app, bench = typer.Typer(), typer.Typer()
    cmd_mapping.register(app, bench)
    app.add_typer(bench, name="bench")
    result = CliRunner().invoke(app, ["bench", "edge", "--json", "--cavs", "8", "--frames", "3", "--vehicles", "30"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    assert figures["decode_ms"] is None and figures["input"] == "synthetic"
    assert figures["descriptors_per_frame"] > 8
    assert figures["all_frames"]["match_ms"]["p50"] > 0 and figures["all_frames"]["frames"] == 3
    assert figures["reuse"]["bytes_with_reuse"] <= figures["reuse"]["bytes_without_reuse"]
