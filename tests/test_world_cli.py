"""The world's CLI commands, on a tiny typer app built like the main one."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from launch.cmd_world import register

CONFIG = """
[town]
size_m = 240.0
num_vehicles = 20
num_parked = 2
num_frames = 8
[lidar]
channels = 16
azimuth_steps = 400
"""


@pytest.fixture(scope="module")
def app():
    app = typer.Typer()
    bench = typer.Typer()
    scenario = typer.Typer()
    register(app, bench, scenario)
    app.add_typer(bench, name="bench")
    app.add_typer(scenario, name="scenario")
    return app


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "small.toml"
    path.write_text(CONFIG)
    return str(path)


def _run(app, *args):
    return CliRunner().invoke(app, list(args))


def test_info_json(app, config):
    result = _run(app, "scenario", "info", "--config", config, "--cavs", "3", "--json")
    assert result.exit_code == 0, result.output
    info = json.loads(result.output)
    assert info["num_cavs"] == 3 and info["num_frames"] == 8 and info["num_vehicles"] == 22


def test_preview_writes_png(app, config, tmp_path):
    out = tmp_path / "p.png"
    result = _run(app, "scenario", "preview", "--config", config, "--seed", "2", "--frame", "1", "--out", str(out))
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_export_then_info_of_the_export(app, config, tmp_path):
    out = tmp_path / "scene"
    result = _run(app, "scenario", "export", "--config", config, "--format", "opv2v", "--out", str(out),
                  "--frames", "2", "--cavs", "2")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["0", "1"]
    info = _run(app, "scenario", "info", "--source", f"opv2v:{out}", "--json")
    assert info.exit_code == 0, info.output
    assert json.loads(info.output)["num_frames"] == 2


def test_bench_lidar_json(app, config):
    result = _run(app, "bench", "lidar", "--config", config, "--scans", "2", "--no-reference", "--json")
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    assert figures["rays_per_scan"] == 16 * 400 and figures["scans"] == 2


@pytest.mark.parametrize(
    "args, hint",
    [
        (("scenario", "info", "--source", "carla"), "opv2v:PATH"),
        (("scenario", "info", "--source", "opv2v:/no/such/folder"), "does not exist"),
        (("scenario", "preview", "--out", "x.jpg"), ".png"),
        (("scenario", "export", "--format", "csv", "--out", "x"), "opv2v"),
        (("scenario", "export", "--out", "x", "--frames", "0"), "at least 1"),
        (("bench", "lidar", "--scans", "0"), "at least 1"),
    ],
)
def test_bad_arguments_exit_nonzero_with_a_hint(app, args, hint):
    result = _run(app, *args)
    assert result.exit_code != 0
    assert hint in result.output


def test_every_option_has_help(app):
    for group in ("scenario", "bench"):
        result = _run(app, group, "--help")
        assert result.exit_code == 0
    for command in (("scenario", "preview"), ("scenario", "info"), ("scenario", "export"), ("bench", "lidar")):
        text = _run(app, *command, "--help").output
        assert "--source" in text or "--format" in text
    import inspect

    from launch import cmd_world

    for function in (cmd_world.preview_command, cmd_world.info_command, cmd_world.export_command,
                     cmd_world.bench_lidar_command):
        for parameter in inspect.signature(function).parameters.values():
            assert parameter.default.help, f"{function.__name__}: {parameter.name} has no help"
