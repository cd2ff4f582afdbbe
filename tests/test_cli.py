"""The CLI: every command has help, and bad arguments exit non-zero with a clear message."""

import subprocess
import sys

import pytest
from typer.testing import CliRunner

from launch.cli import app

runner = CliRunner()


def _commands(group, prefix=()):
    import typer.main

    click_group = typer.main.get_command(group)
    yield prefix
    for name, command in getattr(click_group, "commands", {}).items():
        if hasattr(command, "commands"):
            for sub in command.commands:
                yield (*prefix, name, sub)
        yield (*prefix, name)


@pytest.mark.parametrize("path", sorted(set(_commands(app))))
def test_every_command_has_help(path):
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output
    assert "not implemented" not in result.output.lower()


def test_console_script_lists_commands():
    result = subprocess.run([sys.executable, "-m", "launch", "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0
    assert "bench" in result.stdout and "config" in result.stdout


def test_bad_config_exits_nonzero_naming_the_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[fleet]\ncavz = 3\n")
    result = runner.invoke(app, ["config", "show", "--config", str(path)])
    assert result.exit_code != 0
    assert "cavz" in result.output


@pytest.mark.parametrize("args, named", [
    (["fleet", "up", "--replay", "sometimes"], "--replay"),
    (["fleet", "up", "--clock", "wallclock"], "--clock"),
    (["fleet", "up", "--policy", "best"], "--policy"),
])
def test_bad_fleet_arguments_exit_nonzero_naming_the_option(args, named):
    result = runner.invoke(app, [*args, "--cavs", "1", "--frames", "1"])
    assert result.exit_code != 0
    assert named in result.output


def test_a_bad_representation_dtype_stops_the_fleet_before_it_starts(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[representation]\ndecode_dtype = "half"\n')
    result = runner.invoke(app, ["fleet", "up", "--config", str(path), "--cavs", "1", "--frames", "1", "--out", str(tmp_path / "runs")])
    assert result.exit_code != 0 and "decode_dtype" in result.output and "bfloat16" in result.output, result.output
    assert not (tmp_path / "runs").exists()


def test_processes_that_need_no_model_start_without_torch():
    """The CLI imports a command's heavy parts when the command runs: the emulator, the clock and
    the router start in well under a second, not after importing torch, scipy.signal and
    matplotlib (about 5 s here)."""
    probe = ("import sys, launch.cli, channel_emulator.main, channel_emulator.admission; "
             "print(sorted(m for m in ('torch', 'scipy.signal', 'scipy.stats', 'matplotlib') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    assert result.stdout.strip() == "[]", result.stdout


def test_demo_takes_a_config_under_its_own_options(tmp_path, monkeypatch):
    import launch.fleet
    import launch.summary

    ran = {}
    monkeypatch.setattr(launch.fleet, "run_fleet", lambda config, **kwargs: ran.setdefault("config", config) and tmp_path)
    monkeypatch.setattr(launch.summary, "print_summary", lambda run_dir, json_out=False: None)
    path = tmp_path / "demo.toml"
    path.write_text("[channel]\nbandwidth_hz = 300000.0\n[fleet]\ncavs = 7\n")
    result = runner.invoke(app, ["demo", "--config", str(path), "--frames", "3"])
    assert result.exit_code == 0, result.output
    config = ran["config"]
    assert config.channel.bandwidth_hz == 300000.0  # the file's
    assert config.fleet.frames == 3 and config.fleet.cavs == 20 and config.fleet.clock == "lockstep"  # the demo's options
    bad = tmp_path / "bad.toml"
    bad.write_text("[channel]\nbandwidth = 3\n")
    refused = runner.invoke(app, ["demo", "--config", str(bad)])
    assert refused.exit_code != 0 and "bandwidth" in refused.output
