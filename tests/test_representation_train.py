"""Training end to end on a tiny model, the profile dataset D, the benchmark and the CLI."""

import json

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from adamap.representation.bench import bench_baselines, bench_levels, draco, zstd_float32, zstd_int16
from adamap.representation.dataset import _pack
from adamap.representation.losses import cd_l1
from adamap.representation.model import ModelShape, TunnelVAE
from adamap.representation.profile import Profile, build_profile, load_profile
from adamap.representation.runtime import Representation, load_model, save_weights
from adamap.representation.train import TrainSettings, checkpoint_record, lr_factor, train_vae


def _objects(count: int, *, seed: int = 0):
    rng = np.random.default_rng(seed)
    found = []
    for k in range(count):
        n = int(rng.integers(30, 300))
        p = rng.uniform(-1, 1, (n, 3))
        face = rng.integers(0, 3, n)
        p[np.arange(n), face] = np.sign(p[np.arange(n), face])
        found.append((p, rng.uniform([3.5, 1.6, 1.3], [5, 2, 1.9]), k // 2, k % 5, 10.0))
    return _pack(found)


def _objects_with_poses(count: int, *, seed: int = 0):
    """`_objects` seen by a LiDAR 8 to 30 m away, each with its scan's `lidar_from_box`."""
    from adamap.geometry import world_from_lidar
    from adamap.representation.scan import lidar_from_box

    objects = _objects(count, seed=seed)
    rng = np.random.default_rng(seed + 1)
    sensor = world_from_lidar(0.0, 0.0, 1.9, roll=0.0, pitch=0.0, yaw=0.0)
    objects.lidar_from_box = np.stack([
        lidar_from_box(sensor, center=np.array([*rng.uniform(8, 30, 2) * rng.choice([-1, 1], 2), 0.8]), yaw=float(rng.uniform(-np.pi, np.pi)))
        for _ in range(count)])
    return objects


def test_train_vae_writes_weights_metrics_and_config(tmp_path):
    shape = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))
    settings = TrainSettings(base_steps=4, tunnel_steps=2, batch=4, eval_objects=4, log_every=2, emd_points=16)
    lines = []
    result = train_vae(_objects(20), out_dir=tmp_path, settings=settings, shape=shape, log=lines.append)
    assert result.weights_path.exists() and load_model(result.weights_path).shape == shape
    metrics = json.loads(result.metrics_path.read_text())
    assert set(metrics["per_rf"]) == {"4", "8", "16", "32", "64"}
    for row in metrics["per_rf"].values():
        assert row["objects"] == 4 and row["cd_l1_m_mean"] > 0 and 0 <= row["fscore_10cm"] <= 1
    config = json.loads(result.config_path.read_text())
    assert config["settings"]["base_steps"] == 4
    assert {line["rf"] for line in config["history"]} == {4, 8, 16, 32, 64}
    assert any("RF 64" in line for line in lines)


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    model = TunnelVAE()
    last = model.decoder.layers[-1]
    with torch.no_grad():  # a decoder that outputs one spread cloud: fast exact EMD, unlike a collapsed one
        last.weight.zero_()
        last.bias.copy_(torch.from_numpy(_objects(1, seed=9).resampled(1024, rng=np.random.default_rng(0))[0].reshape(-1)))
    path = save_weights(model, tmp_path_factory.mktemp("w") / "vae.npz")
    return path, Representation.load(path)


def test_profile_levels_round_trip(untrained, tmp_path):
    _, rep = untrained
    objects = _objects(2, seed=1)
    clouds = objects.resampled(1024, rng=np.random.default_rng(0))
    profile = build_profile(rep, clouds, objects.sizes, objects.num_points)
    assert len(profile.levels) == 10
    level = profile.level(64, "float16")
    assert level.latent_bytes == 32 and profile.level(64, "int8").latent_bytes == 18
    np.testing.assert_array_equal(level.num_points, objects.num_points)
    np.testing.assert_allclose(level.loss, level.cd_m + 1e-4 * level.emd_m)
    assert level.encode_ms > 0 and level.decode_ms > 0
    loaded = load_profile(profile.save(tmp_path / "profile.npz"))
    assert isinstance(loaded, Profile)
    again = loaded.level(16, "int8")
    np.testing.assert_array_equal(again.cd_m, profile.level(16, "int8").cd_m)
    assert again.precision == "int8" and again.rf == 16
    with pytest.raises(KeyError):
        loaded.level(12)


def test_baseline_codecs():
    points = np.random.default_rng(0).uniform(-2, 2, (500, 3)).astype(np.float32)
    size, back = zstd_float32(points)
    assert size > 0 and np.array_equal(back, points)
    size, back = zstd_int16(points)
    assert size < points.nbytes and np.abs(back - points).max() <= 0.005 + 1e-6
    size, back = draco(points)
    assert size < points.nbytes and cd_l1(points, back) < 0.01


def test_bench_levels_and_baselines(untrained):
    _, rep = untrained
    objects = _objects(3, seed=2)
    clouds = objects.resampled(1024, rng=np.random.default_rng(0))
    levels = bench_levels(rep, objects, clouds, with_emd=False)
    assert len(levels) == 10
    assert levels["rf64_float16"]["bytes_per_object"] == 32
    assert levels["rf4_int8"]["compression_ratio_mean"] == pytest.approx(np.mean(objects.num_points * 12 / 258))
    baselines = bench_baselines(objects)
    assert baselines["zstd_float32"]["cd_m_mean"] == 0.0
    assert 0 < baselines["draco_1cm"]["cd_m_mean"] < 0.01


def test_cli_registers_train_vae_and_bench_representation(untrained, tmp_path):
    from launch import cmd_representation

    app, bench, train = typer.Typer(), typer.Typer(), typer.Typer()
    cmd_representation.register(app, bench, train)
    app.add_typer(bench, name="bench")
    app.add_typer(train, name="train")
    weights, _ = untrained
    holdout = _objects(2, seed=3).save(tmp_path / "holdout.npz")
    runner = CliRunner()
    figure = tmp_path / "figure.png"
    result = runner.invoke(app, ["bench", "representation", "--json", "--no-emd", "--weights", str(weights), "--holdout", str(holdout), "--figure", str(figure)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["objects"] == 2 and "draco_1cm" in data["baselines"]
    assert data["decode_dtype"] == data["encode_dtype"] in ("float32", "bfloat16")  # auto: as the edge and the vehicles on this machine
    assert figure.read_bytes()[:4] == b"\x89PNG"
    refused = runner.invoke(app, ["bench", "representation", "--weights", str(weights), "--holdout", str(holdout), "--decode-dtype", "float16"])
    assert refused.exit_code != 0 and "--decode-dtype" in refused.output and "bfloat16" in refused.output, refused.output
    refused = runner.invoke(app, ["bench", "representation", "--weights", str(weights), "--holdout", str(holdout), "--encode-dtype", "half"])
    assert refused.exit_code != 0 and "--encode-dtype" in refused.output, refused.output
    help_text = runner.invoke(app, ["train", "vae", "--help"]).output
    assert "--steps" in help_text and "--out" in help_text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--device", "abacus"], "is not a torch device"),
        (["--decoder", "512,0"], "positive layer widths"),
        (["--conv", "wide"], "positive layer widths"),
        (["--schedule", "linear"], "choose one of cosine, wsd"),
        (["--decay-steps", "100"], "belongs to the wsd schedule"),
    ],
)
def test_train_vae_refuses_a_bad_device_or_shape_before_building_anything(tmp_path, args, message):
    from launch import cmd_representation

    app, bench, train = typer.Typer(), typer.Typer(), typer.Typer()
    cmd_representation.register(app, bench, train)
    app.add_typer(train, name="train")
    result = CliRunner().invoke(app, ["train", "vae", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache"), *args])
    assert result.exit_code != 0 and message in result.output, result.output
    assert not (tmp_path / "cache").exists() and not (tmp_path / "out").exists()  # refused before the dataset or the model


def test_training_on_the_cpu_device_and_a_clear_error_where_cuda_is_missing(tmp_path):
    # `device="cpu"` goes through the same moves of the model and the batches that a CUDA device takes
    shape = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))
    settings = TrainSettings(base_steps=2, tunnel_steps=1, batch=4, eval_objects=4, log_every=1, emd_points=16, emd_warmup=0, device="cpu",
                             threads=2)  # and the EMD assignments in a pool of two threads, as beside an accelerator
    result = train_vae(_objects(20), out_dir=tmp_path, settings=settings, shape=shape, log=lambda line: None)
    assert load_model(result.weights_path).shape == shape
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            train_vae(_objects(20), out_dir=tmp_path / "cuda", settings=TrainSettings(device="cuda"), shape=shape, log=lambda line: None)


class _Stop(Exception):
    pass


def _stop_at(text: str):
    def log(line: str) -> None:
        if text in line:
            raise _Stop(line)
    return log


def _weights(path) -> dict:
    with np.load(path) as data:
        return {name: data[name] for name in data.files if name != "__shape__"}


def test_a_resumed_run_takes_the_steps_of_an_uninterrupted_one(tmp_path):
    shape = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))
    settings = TrainSettings(base_steps=6, tunnel_steps=3, batch=4, eval_objects=4, log_every=1, emd_points=16, emd_warmup=2, checkpoint_every=2)
    objects = _objects(20)
    whole = train_vae(objects, out_dir=tmp_path / "whole", settings=settings, shape=shape, log=lambda line: None)
    with pytest.raises(_Stop):  # stopped during step 5 of the base stage: the checkpoint holds step 4
        train_vae(objects, out_dir=tmp_path / "parts", settings=settings, shape=shape, log=_stop_at(" 5/6 "))
    with pytest.raises(_Stop):  # and again in RF 16's stage, after the checkpoint at the end of RF 8's
        train_vae(objects, out_dir=tmp_path / "parts", settings=settings, shape=shape, resume=True, log=_stop_at("RF 16 [" ))
    lines = []
    parts = train_vae(objects, out_dir=tmp_path / "parts", settings=settings, shape=shape, resume=True, log=lines.append)
    assert any("resuming" in line and "stage 1 (RF 8) after step 3" in line for line in lines)
    first, second = _weights(whole.weights_path), _weights(parts.weights_path)
    assert first.keys() == second.keys()
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    history = [(line["rf"], line["step"]) for line in json.loads(parts.config_path.read_text())["history"]]
    assert history == [(line["rf"], line["step"]) for line in json.loads(whole.config_path.read_text())["history"]]
    assert [(r["tunnel"], r["step"]) for r in json.loads(parts.config_path.read_text())["resumes"]] == [(0, 5), (2, 1)]
    record = checkpoint_record(tmp_path / "parts")  # what --evaluate-only records
    assert [(r["tunnel"], r["step"]) for r in record["resumes"]] == [(0, 5), (2, 1)]
    assert [(line["rf"], line["step"]) for line in record["history"]] == history
    assert record["elapsed_s"] == pytest.approx(json.loads(parts.metrics_path.read_text())["train_s"])


def test_resume_refuses_a_plan_that_would_not_have_written_the_checkpoint(tmp_path):
    shape = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))
    base = dict(tunnel_steps=1, batch=4, eval_objects=4, log_every=1, emd_points=16, checkpoint_every=2)
    objects = _objects(20)
    for schedule, out in (("cosine", "c"), ("wsd", "w")):
        settings = TrainSettings(base_steps=10, schedule=schedule, decay_steps=5, **base)
        with pytest.raises(_Stop):
            train_vae(objects, out_dir=tmp_path / out, settings=settings, shape=shape, log=_stop_at(" 5/10 "))
    longer = dict(base_steps=12, decay_steps=6, **base)
    with pytest.raises(ValueError, match="would not have used"):  # cosine: step 1 to 4 would have had other rates
        train_vae(objects, out_dir=tmp_path / "c", settings=TrainSettings(schedule="cosine", **longer), shape=shape, resume=True, log=lambda line: None)
    with pytest.raises(ValueError, match="batch 4"):
        train_vae(objects, out_dir=tmp_path / "w", settings=TrainSettings(schedule="wsd", **{**longer, "batch": 8}), shape=shape, resume=True, log=lambda line: None)
    with pytest.raises(ValueError, match="past the 3 steps"):
        train_vae(objects, out_dir=tmp_path / "w", settings=TrainSettings(schedule="wsd", **{**longer, "base_steps": 3}), shape=shape, resume=True, log=lambda line: None)
    lines = []  # wsd: held until step 6 of 12, so a run at step 4 of 10 goes on to 12
    result = train_vae(objects, out_dir=tmp_path / "w", settings=TrainSettings(schedule="wsd", **longer), shape=shape, resume=True, log=lines.append)
    assert any("12/12" in line for line in lines)
    assert json.loads(result.config_path.read_text())["settings"]["base_steps"] == 12


def test_learning_rate_schedules():
    cosine = [lr_factor(s, 10) for s in range(10)]
    assert cosine[0] == 1.0 and all(a > b for a, b in zip(cosine, cosine[1:])) and lr_factor(10, 10) == pytest.approx(0.05)
    wsd = [lr_factor(s, 10, schedule="wsd", decay_steps=4) for s in range(11)]
    assert lr_factor(7, 10, schedule="wsd") == 1.0 and lr_factor(9, 10, schedule="wsd") < 1.0  # 0: a fifth of the stage
    assert wsd[:7] == [1.0] * 7 and all(a > b for a, b in zip(wsd[6:], wsd[7:])) and wsd[10] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="unknown schedule"):
        lr_factor(0, 10, schedule="linear")


def test_two_workers_train_together(tmp_path):
    shape = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))
    settings = TrainSettings(base_steps=4, tunnel_steps=1, batch=4, eval_objects=4, log_every=2, emd_points=16, emd_warmup=1, workers=2)
    objects = _objects(20)
    result = train_vae(objects, out_dir=tmp_path / "two", settings=settings, shape=shape, log=print)
    config = json.loads(result.config_path.read_text())
    assert config["settings"]["workers"] == 2 and [line["step"] for line in config["history"] if line["rf"] == 4] == [2, 4]
    one = train_vae(objects, out_dir=tmp_path / "one", settings=TrainSettings(**{**settings.__dict__, "workers": 1}), shape=shape, log=lambda line: None)
    # the same first weights, but each step of two workers averages two batches, one of which a single worker never draws
    first, second = _weights(result.weights_path), _weights(one.weights_path)
    assert any(not np.array_equal(first[name], second[name]) for name in first if name.startswith("decoder"))
    assert np.isfinite(result.metrics["per_rf"]["4"]["cd_l1_m_mean"])


def test_cli_resume_refuses_changed_settings_with_a_message(tmp_path):
    from adamap.representation.dataset import TownDatasetSpec
    from launch import cmd_representation

    app, bench, train = typer.Typer(), typer.Typer(), typer.Typer()
    cmd_representation.register(app, bench, train)
    app.add_typer(train, name="train")
    spec = TownDatasetSpec(seeds=(0,), cavs=2, frames=5, frame_step=5)
    _objects(20).save(tmp_path / "cache" / f"vae_objects_{spec.key()}.npz")  # the cached dataset: no town is built
    (tmp_path / "small.toml").write_text("[representation]\nnum_points = 64\n")
    args = ["train", "vae", "--steps", "4", "--tunnel-steps", "1", "--batch", "4", "--eval-objects", "4", "--seeds", "0", "--cavs", "2",
            "--frames", "5", "--frame-step", "5", "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "out"), "--conv", "8,16",
            "--decoder", "32", "--tunnel-hidden", "0", "--config", str(tmp_path / "small.toml"), "--checkpoint-every", "2"]
    runner = CliRunner()
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    assert (tmp_path / "out" / "checkpoint.pt").exists() and (tmp_path / "out" / "profile.npz").exists()
    refused = runner.invoke(app, [*args, "--resume", "--batch", "8"], env={"COLUMNS": "400"})  # no wrapped message
    assert refused.exit_code != 0 and "resume with the checkpoint's settings: batch 4 (asked 8)" in refused.output, refused.output
    again = runner.invoke(app, [*args, "--resume"])  # the finished run: nothing left to train, scored again
    assert again.exit_code == 0 and "resuming" in again.output and "RF  4 [" not in again.output, again.output


def test_bench_measures_the_reconstructions_on_the_rays_where_the_sample_keeps_its_poses(untrained, tmp_path):
    from adamap.config import LidarConfig
    from adamap.representation.bench import bench_representation
    from adamap.representation.scan import snapper

    weights, rep = untrained
    objects = _objects(3, seed=2)
    clouds = objects.resampled(1024, rng=np.random.default_rng(0))
    plain = bench_levels(rep, objects, clouds, with_emd=False)["rf4_float16"]
    assert not plain["on_rays"] and plain["cd_m_mean"] == plain["decoder_cd_m_mean"] and plain["snap_ms_per_object"] == 0
    objects.lidar_from_box = _objects_with_poses(3, seed=2).lidar_from_box
    snap = snapper(objects.sizes, objects.lidar_from_box, LidarConfig())
    moved = bench_levels(rep, objects, clouds, with_emd=False, snap=snap)["rf4_float16"]
    assert moved["on_rays"] and moved["decoder_cd_m_mean"] == pytest.approx(plain["cd_m_mean"])
    assert moved["cd_m_mean"] != pytest.approx(moved["decoder_cd_m_mean"])
    assert moved["decode_ms_per_object"] >= moved["snap_ms_per_object"] > 0
    path = objects.save(tmp_path / "posed.npz")
    assert bench_representation(weights=weights, holdout=path, with_emd=False)["on_rays"]
    assert not bench_representation(weights=weights, holdout=path, with_emd=False, on_rays=False)["on_rays"]


def test_bench_takes_the_held_out_split_of_a_dataset_cache_as_the_weights_record_it(untrained, tmp_path):
    import shutil

    from adamap.representation.bench import bench_representation
    from adamap.representation.dataset import split_by_vehicle

    weights, _ = untrained
    folder = tmp_path / "weights"
    folder.mkdir()
    shutil.copy(weights, folder / "vae.npz")
    cache = _objects(8, seed=4).save(tmp_path / "cache.npz")
    (folder / "train_config.json").write_text(json.dumps({"dataset": {"objects": 8}, "settings": {"held_out": 0.5, "seed": 1}}))
    _, test = split_by_vehicle(_objects(8, seed=4), held_out=0.5, seed=1)
    result = bench_representation(weights=folder / "vae.npz", held_out_of=cache, with_emd=False)
    assert result["objects"] == len(test) == 4 and not result["on_rays"]
    (folder / "train_config.json").write_text(json.dumps({"dataset": {"objects": 9}, "settings": {"held_out": 0.5, "seed": 1}}))
    with pytest.raises(ValueError, match="holds 8 objects"):
        bench_representation(weights=folder / "vae.npz", held_out_of=cache, with_emd=False)
    with pytest.raises(ValueError, match="no .*train_config.json"):
        bench_representation(weights=weights, held_out_of=cache, with_emd=False)
    # weights that list their vehicles: those held out, from any dataset of theirs
    (folder / "train_config.json").write_text(json.dumps({"dataset": {"objects": 40, "training_vehicles": [0, 1, 2], "held_out_vehicles": [3]}}))
    assert bench_representation(weights=folder / "vae.npz", held_out_of=cache, with_emd=False)["objects"] == 2  # vehicle 3's two
    (folder / "train_config.json").write_text(json.dumps({"dataset": {"objects": 40, "training_vehicles": [0, 1], "held_out_vehicles": [3]}}))
    with pytest.raises(ValueError, match="1 vehicles that the weights' split does not list"):
        bench_representation(weights=folder / "vae.npz", held_out_of=cache, with_emd=False)


def test_profile_times_what_a_vehicle_encodes_and_scores_what_the_edge_reconstructs(untrained):
    from adamap.representation.bench import encoder_clouds

    _, rep = untrained
    from adamap.config import LidarConfig
    from adamap.representation.scan import snapper

    objects = _objects_with_poses(3, seed=5)
    clouds = objects.resampled(1024, rng=np.random.default_rng(0))

    plain = build_profile(rep, clouds, objects.sizes, objects.num_points, precisions=("float16",))
    edge = build_profile(rep, clouds, objects.sizes, objects.num_points, precisions=("float16",),
                         snap=snapper(objects.sizes, objects.lidar_from_box, LidarConfig()), own=encoder_clouds(objects, clouds))
    for a, b in zip(plain.levels, edge.levels):
        assert b.encode_ms > 0 and b.decode_ms > 0
        assert not np.allclose(a.cd_m, b.cd_m)  # the reconstructions on the rays are scored


def _two_towns():
    """`_objects` of town 0 (ten vehicles) and of town 1 (ten more), as a two-seed dataset holds them."""
    from adamap.representation.dataset import TOWN_KEY, concatenate

    second = _objects(20, seed=5)
    second.vehicle_keys = second.vehicle_keys + TOWN_KEY
    return concatenate([_objects(20), second])


def test_a_fine_tune_starts_from_the_weights_and_keeps_their_vehicles_on_their_sides(tmp_path):
    from adamap.representation.train import InitError, init_split

    shape = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))
    quiet = dict(log=lambda line: None, shape=shape)
    first = train_vae(_objects(20), out_dir=tmp_path / "first", settings=TrainSettings(base_steps=3, tunnel_steps=1, batch=4, eval_objects=4, emd_points=16),
                      dataset_info={"seeds": [0], "objects": 20}, **quiet)
    listed = json.loads(first.config_path.read_text())["dataset"]
    assert len(listed["training_vehicles"]) + len(listed["held_out_vehicles"]) == 10
    objects = _two_towns()
    settings = TrainSettings(base_steps=1, tunnel_steps=1, batch=4, eval_objects=4, emd_points=16, lr=1e-9, init=str(first.weights_path))
    tuned = train_vae(objects, out_dir=tmp_path / "tuned", settings=settings, **quiet)
    before, after = _weights(first.weights_path), _weights(tuned.weights_path)
    for name in (name for name in before if "running_" not in name and "num_batches" not in name):
        # a learning rate of 1e-9 leaves the weights it started from (batch norm's statistics move on)
        np.testing.assert_allclose(after[name], before[name], rtol=2e-3, atol=1e-6, err_msg=name)
    split = json.loads(tuned.config_path.read_text())["dataset"]
    assert set(listed["training_vehicles"]) <= set(split["training_vehicles"])
    assert set(listed["held_out_vehicles"]) <= set(split["held_out_vehicles"])
    assert len(split["held_out_vehicles"]) == len(listed["held_out_vehicles"]) + 2  # a fifth of town 1's ten
    # weights written before the vehicles were listed: the split their settings make of their towns' objects
    old = json.loads(first.config_path.read_text())
    old["dataset"] = {"seeds": [0], "objects": 20}
    first.config_path.write_text(json.dumps(old))
    train_keys, test_keys = init_split(objects, settings)
    assert list(train_keys) == listed["training_vehicles"] and list(test_keys) == listed["held_out_vehicles"]
    with pytest.raises(InitError, match="does not hold its dataset"):
        init_split(_objects(12), settings)
    with pytest.raises(InitError, match="holds a model of shape"):
        train_vae(objects, out_dir=tmp_path / "other", settings=settings, log=lambda line: None,
                  shape=ModelShape(num_points=64, conv=(8, 24), decoder=(32,)))
    with pytest.raises(InitError, match="holds a model of shape"):  # a narrower decoder cannot start from a wider one
        train_vae(objects, out_dir=tmp_path / "other", settings=settings, log=lambda line: None,
                  shape=ModelShape(num_points=64, conv=(8, 16), decoder=(16,)))


def test_a_fine_tune_can_grow_the_decoder_it_starts_from(tmp_path):
    shape = ModelShape(num_points=64, conv=(8, 16), decoder=(32,))
    first = train_vae(_objects(20), out_dir=tmp_path / "first", settings=TrainSettings(base_steps=3, tunnel_steps=1, batch=4, eval_objects=4, emd_points=16),
                      dataset_info={"seeds": [0], "objects": 20}, log=lambda line: None, shape=shape)
    wider = ModelShape(num_points=64, conv=(8, 16), decoder=(48, 40))
    settings = TrainSettings(base_steps=1, tunnel_steps=1, batch=4, eval_objects=4, emd_points=16, lr=1e-9, init=str(first.weights_path))
    tuned = train_vae(_objects(20), out_dir=tmp_path / "tuned", settings=settings, log=lambda line: None, shape=wider)
    before, after = load_model(first.weights_path), load_model(tuned.weights_path)
    assert after.shape == wider
    clouds = torch.rand(3, 64, 3) * 2 - 1
    with torch.no_grad():
        for rf in shape.rfs:
            # grown to compute what it started from, then barely moved at a learning rate of 1e-9 (float16 on disk)
            torch.testing.assert_close(after(clouds, rf=rf, sample=False)[0], before(clouds, rf=rf, sample=False)[0], atol=5e-3, rtol=0)


def test_cli_init_refuses_weights_it_cannot_start_from(tmp_path):
    from launch import cmd_representation

    app, bench, train = typer.Typer(), typer.Typer(), typer.Typer()
    cmd_representation.register(app, bench, train)
    app.add_typer(train, name="train")
    args = ["train", "vae", "--steps", "1", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]
    runner = CliRunner()
    missing = runner.invoke(app, [*args, "--init", str(tmp_path / "none.npz")], env={"COLUMNS": "400"})
    assert missing.exit_code == 2 and "no such weights file" in missing.output, missing.output
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()  # refused before any town is built
