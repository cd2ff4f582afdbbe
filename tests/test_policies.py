"""Every policy behind one interface, the registry, and the CLI commands."""

import dataclasses
import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from adamap.control import ObjectBoxes, RatePredictor
from adamap.control.synthetic import synthetic_profile
from adamap.policies import CODECS, POLICIES, DecisionContext, make_policy
from adamap.schema import SHAPE_CODECS

CAR = [4.5, 1.8, 1.5]
BUS = [12.0, 2.5, 3.2]
PROFILE = synthetic_profile()


def _context(*, good=None, agrees=None):
    # ego 0 at the origin; object 0 (a bus) seen by 9 CAVs around it, object 1 only by the ego, object 2
    # hidden from CAV 1 behind object 0 (a blind spot of a neighbour)
    objects = ObjectBoxes([[12.0, 0.0, 1.6], [0.0, 15.0, 0.75], [24.0, 0.0, 0.75]], [BUS, CAR, CAR], [0.0] * 3)
    viewers = {0: np.array([0.0, 0.0, 2.5]), 1: np.array([5.0, 0.0, 2.5])}
    for i, angle in enumerate(np.linspace(0.3, 2 * np.pi - 0.3, 7)):
        viewers[10 + i] = np.array([12 + 7 * np.cos(angle), 7 * np.sin(angle), 2.5])
    predictor = RatePredictor()
    predictor.observe_rate(800e3)
    return DecisionContext(
        vehicle_id=0,
        objects=objects,
        num_points=np.array([900, 1500, 60]),
        viewers=viewers,
        occluders=objects,
        rates=predictor,
        profile=PROFILE,
        has_good_shape=good,
        map_agrees=agrees,
        rng=np.random.default_rng(0),
    )


@pytest.mark.parametrize("name", list(POLICIES))
def test_every_policy_decides_per_object_with_valid_codecs(name):
    decision = make_policy(name).decide(_context())
    assert len(decision.send) == len(decision.codecs) == len(decision.rfs) == 3
    assert set(decision.codecs) <= set(CODECS) <= set(SHAPE_CODECS)
    for send, codec, rf in zip(decision.send, decision.codecs, decision.rfs):
        assert rf in (0, 4, 8, 16, 32, 64)
        assert (rf > 0) == codec.startswith("vae")
        if not send:
            assert codec == "none"


def test_the_family_differs_as_named():
    context = _context()
    adamap = make_policy("adamap").decide(context)
    assert not adamap.send[0] and adamap.send[1]  # redundant views of object 0 are left to others
    lite = make_policy("adamap-lite").decide(context)
    assert lite.send.all() and (lite.rfs == 64).all()
    assert make_policy("no-select").decide(context).send.all()
    no_adapt = make_policy("no-adapt").decide(context)
    assert (no_adapt.send == adamap.send).all() and (no_adapt.rfs[no_adapt.send] == 4).all()
    raw = make_policy("no-represent").decide(context)
    assert [c for c, s in zip(raw.codecs, raw.send) if s] == ["zstd-float32"] * int(raw.send.sum())
    assert make_policy("vips").decide(context).codecs == ["zstd-float32"] * 3
    assert make_policy("no-track").localization == "detector" and make_policy("adamap").localization == "hybrid"


def test_reuse_sends_a_keep_alive_row_for_good_shapes():
    decision = make_policy("adamap-reuse").decide(_context(good=np.array([False, True, False])))
    assert decision.send[1] and decision.keep_alive.tolist() == [False, True, False]
    assert decision.codecs[1] == "none" and decision.rfs[1] == 0


def test_reuse_sends_nothing_of_an_object_the_map_already_tracks_with_its_shape():
    good, agrees = np.array([False, True, True]), np.array([True, True, False])
    reuse = make_policy("adamap-reuse").decide(_context(good=good, agrees=agrees))
    adamap = make_policy("adamap").decide(_context(good=good, agrees=agrees))
    assert adamap.send[1] and not reuse.send[1]  # good shape, and the map predicts it: nothing to say
    assert reuse.send[2] == adamap.send[2] == reuse.keep_alive[2] and reuse.codecs[2] == "none"  # if sent, as a row
    assert not reuse.send[0] or (reuse.codecs[0].startswith("vae") and not reuse.keep_alive[0])  # no shape in the map


def test_reuse_sends_shapes_at_the_cheapest_level_of_the_ladder():
    from adamap.config import ControlConfig
    from adamap.control.profile_model import cached_profile_model

    control = ControlConfig()
    ladder = cached_profile_model(PROFILE, precisions=control.precisions, min_gain=control.level_min_gain)
    reuse = make_policy("adamap-reuse").decide(_context())
    shaped = [i for i, codec in enumerate(reuse.codecs) if codec != "none"]
    assert shaped  # an empty map: every selected object needs its shape
    for i in shaped:
        assert reuse.codecs[i] == f"vae-{ladder.precisions[-1]}" and reuse.rfs[i] == ladder.rfs[-1] == ladder.rfs.max()
    assert ladder.latent_bytes[-1] == ladder.latent_bytes.min()
    adamap = make_policy("adamap").decide(_context())
    assert any(adamap.rfs[i] < ladder.rfs[-1] for i in shaped if adamap.send[i])  # the optimiser spends more


def test_reuse_sends_no_descriptor_of_an_object_whose_shape_the_map_holds():
    good, agrees = np.array([True, True, True]), np.array([False, False, False])
    reuse = make_policy("adamap-reuse").decide(_context(good=good, agrees=agrees))
    assert reuse.send.any() and (reuse.keep_alive == reuse.send).all()  # every sent object goes as a row
    assert reuse.codecs == ["none"] * 3 and (reuse.rfs == 0).all()
    assert make_policy("adamap").decide(_context(good=good, agrees=agrees)).keep_alive is None


def test_where2comm_sends_the_blind_spots_of_neighbours():
    decision = make_policy("where2comm").decide(_context())
    assert decision.send[2] and decision.codecs[2] == "zstd-float32"


def test_unknown_policy_names_the_valid_ones():
    with pytest.raises(ValueError, match="adamap-lite"):
        make_policy("adamapp")


def test_cli_lists_policies_and_benches_the_control_plane():
    from launch.cmd_control import register

    app, bench = typer.Typer(), typer.Typer()
    app.add_typer(bench, name="bench")
    register(app, bench)
    runner = CliRunner()
    listing = runner.invoke(app, ["policies"])
    assert listing.exit_code == 0 and all(name in listing.output for name in POLICIES)
    result = runner.invoke(app, ["bench", "control", "--json", "--trials", "5", "--objects", "10"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    assert figures["trials"] == 5 and figures["total"]["wall_p99_ms"] >= figures["select"]["wall_p50_ms"] > 0


def test_the_vehicle_runtime_form_of_the_context():
    from adamap.config import AdaMapConfig

    objects = ObjectBoxes([[10.0, 0.0, 0.75]], [CAR], [0.0])
    predictor = RatePredictor()
    predictor.observe(rate_bps=900e3, size_bytes=2000, transmission_ms=18.0, edge_ms=1.0)
    context = DecisionContext(
        vehicle_id=4, lidar_position_m=np.array([0.0, 0.0, 2.5]), objects=objects, occluders=objects,
        num_points=np.array([700]), viewers={5: np.array([30.0, 0.0, 2.5])}, has_good_shape=np.array([False]),
        rates=predictor, localize_ms=6.0, previous_log2_rf=np.array([np.nan]), previous_lambda=0.0,
        profile=PROFILE, rng=np.random.default_rng(0),
    )
    decision = make_policy("adamap", config=AdaMapConfig()).decide(context)
    assert decision.send[0] and decision.codecs[0].startswith("vae") and decision.predicted_p >= 0.99


def test_policies_of_a_process_share_the_shipped_profile():
    # each CAV has its own policy: reading the profile per CAV cost its first frame about 14 ms
    # and defeated the optimiser's per-profile cache
    context = dataclasses.replace(_context(), profile=None)
    first, second = make_policy("adamap"), make_policy("adamap-reuse")
    assert first.profile_for(context) is second.profile_for(context)
    assert first.profile_for(context).levels  # the shipped one, not an empty stand-in
    assert first.profile_for(_context()) is PROFILE  # a context's own profile still wins
