"""Config: defaults from the paper, documented fields, strict TOML loading, saved runs."""

import dataclasses

import pytest

from adamap import config as configs


def test_paper_defaults():
    cfg = configs.AdaMapConfig()
    assert cfg.control.latency_budget_ms == 100.0 and cfg.control.percentile == 0.99
    assert cfg.perception.rle_threshold_m == 0.5
    assert cfg.representation.rfs == (4, 8, 16, 32, 64) and cfg.representation.num_points == 1024
    assert cfg.representation.beta == 1e-4
    assert (cfg.control.subspaces, cfg.control.density_threshold) == (4, 1024)
    assert (cfg.lidar.channels, cfg.lidar.range_m, cfg.lidar.mount_above_roof_m) == (64, 50.0, 1.0)
    assert cfg.channel.bandwidth_hz == 200e3
    assert (cfg.town.num_vehicles, cfg.town.num_frames) == (150, 100)


def test_every_field_has_a_docstring():
    for section in dataclasses.fields(configs.AdaMapConfig):
        cls = section.type if isinstance(section.type, type) else type(getattr(configs.AdaMapConfig(), section.name))
        docs = configs.field_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
        assert not missing, f"{cls.__name__} fields without a docstring: {missing}"


def test_toml_overrides_and_round_trip(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[town]\nseed = 3\n[channel]\nbandwidth_hz = 300e3\nbs_positions = [[10.0, -5.0]]\n')
    cfg = configs.load_config(path)
    assert cfg.town.seed == 3 and cfg.channel.bandwidth_hz == 300e3
    assert cfg.channel.bs_positions == ((10.0, -5.0),)
    saved = configs.save_config(cfg, tmp_path / "out" / "config.toml")
    assert configs.load_config(saved) == cfg


@pytest.mark.parametrize(
    "text, message",
    [
        ("[town]\nseeed = 3\n", "unknown key 'seeed'"),
        ("[towns]\nseed = 3\n", "unknown key 'towns'"),
        ("[town]\nseed = 'three'\n", "town.seed: expected an integer"),
        ("[town]\nseed = 1.5\n", "expected an integer"),
        ("[fleet]\ncavs = true\n", "expected an integer"),
        ("[town\n", "not valid TOML"),
    ],
)
def test_bad_files_name_the_key_and_the_file(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(configs.ConfigError, match=message) as error:
        configs.load_config(path)
    assert str(path) in str(error.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(configs.ConfigError, match="no such config file"):
        configs.load_config(tmp_path / "absent.toml")


def test_replace_nested():
    cfg = configs.replace(configs.AdaMapConfig(), town__seed=9, fleet__cavs=4)
    assert cfg.town.seed == 9 and cfg.fleet.cavs == 4
