"""`bench edge` runs end to end on a small town fleet and reports what it measured."""

import json

from typer.testing import CliRunner


def test_bench_edge_command_prints_measured_json():
    import typer

    from launch import cmd_mapping

    app, bench = typer.Typer(), typer.Typer()
    cmd_mapping.register(app, bench)
    app.add_typer(bench, name="bench")
    result = CliRunner().invoke(app, ["bench", "edge", "--json", "--cavs", "8", "--frames", "3", "--vehicles", "30",
                                      "--arrival-spread-ms", "20"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    assert figures["input"] == "town" and figures["shapes"] == "vae"
    assert figures["descriptors_per_frame"] > 0
    assert 0 < figures["shapes_decoded_per_frame"] <= figures["descriptors_per_frame"]
    frames = figures["all_frames"]
    assert frames["frames"] == 3 and frames["decode_ms"]["p50"] > 0 and frames["match_ms"]["p50"] > 0
    assert frames["decode_ms"]["p50"] >= frames["report_decode_ms"]["p50"]
    assert figures["update_bytes_mean"]["delta"] > 0 and figures["update_bytes_mean"]["snapshot"] > 0
    assert figures["quality_last_frame"]["completeness"] > 0.5
    assert figures["reuse"]["bytes_with_reuse"] <= figures["reuse"]["bytes_without_reuse"]
