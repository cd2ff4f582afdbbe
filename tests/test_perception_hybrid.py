"""The hybrid localizer: the RLE switch, its timing records, the modes, and the scoring."""

import dataclasses

import numpy as np
import pytest
from typer.testing import CliRunner

from adamap.config import PerceptionConfig
from adamap.geometry import world_from_lidar
from adamap.perception.bench import bench_localization
from adamap.perception.detection import Detection
from adamap.perception.hybrid import HybridLocalizer
from adamap.perception.scoring import score_frame
from adamap.perception.synthetic import BoxWorldSource
from adamap.world.source import GroundTruthBoxes, SensorFrame


class ScriptedDetector:
    """Reports one vehicle at the LiDAR-frame centre the test scripts for each frame."""

    def __init__(self, centers):
        self.centers = list(centers)

    def detect(self, frame, *, background=None):
        center = np.array([*self.centers[frame.frame], 0.7])
        return [Detection(center, np.array([4.6, 1.8, 1.45]), 0.0, "sedan", 0.9, np.array([0, 1, 2]))]


def frame_at(index, *, ego_x=0.0):
    truth = GroundTruthBoxes(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64))
    points = np.array([[5.0, 0.0, 0.5, 1.0], [5.5, 0.2, 0.9, 1.0], [6.0, -0.3, 1.2, 1.0]], dtype=np.float32)
    pose = world_from_lidar(ego_x, 0.0, 0.0, roll=0.0, pitch=0.0, yaw=0.0)
    return SensorFrame(7, index, index * 100_000_000, points, pose, np.zeros(3), truth, np.full(3, -1))


def test_rle_switch_goes_to_tracking_and_back():
    # Constant 10 m/s for 8 frames, then the detector sees the car 2 m off (a hard brake).
    centers = [(5.0 + 1.0 * i, 0.0) for i in range(8)] + [(5.0 + 7.0 + 1.0 - 2.0, 0.0), (5.0 + 7.0, 0.0)]
    localizer = HybridLocalizer(PerceptionConfig(), detector=ScriptedDetector(centers))
    results = [localizer.step(frame_at(i)) for i in range(len(centers))]
    used = [r.used_tracking for r in results]
    assert used[:2] == [False, False]
    assert all(used[4:9])
    assert results[8].rle_m.max() > 0.5 and not results[8].next_uses_tracking
    assert used[9] is False
    for r in results:
        assert r.detect_ms >= 0 and r.track_ms >= 0
        expected = r.predict_ms + r.extract_ms if r.used_tracking else r.detect_ms + r.track_ms
        assert r.latency_ms == pytest.approx(expected) and r.predict_ms <= r.track_ms
    tracked = results[6].objects[0]
    assert tracked.source == "tracking" and tracked.kalman_covariance.shape == (4, 4)
    assert np.allclose(tracked.velocity_mps[:2], [10.0, 0.0], atol=0.5)
    assert results[0].objects[0].source == "detection"


class CountingDetector(ScriptedDetector):
    def __init__(self, centers):
        super().__init__(centers)
        self.calls = 0

    def detect(self, frame, *, background=None):
        self.calls += 1
        return super().detect(frame, background=background)


def test_a_tracking_frames_output_is_ready_before_its_detector_runs():
    centers = [(5.0 + 1.0 * i, 0.0) for i in range(8)]
    split_detector = CountingDetector(centers)
    split = HybridLocalizer(PerceptionConfig(), detector=split_detector)
    whole = HybridLocalizer(PerceptionConfig(), detector=ScriptedDetector(centers))
    stepped = [whole.step(frame_at(i)) for i in range(8)]
    for i, reference in enumerate(stepped):
        result = split.localize(frame_at(i))
        assert result.used_tracking == reference.used_tracking
        if result.used_tracking:
            assert split_detector.calls == i and np.isnan(result.detect_ms)  # the output came first
            assert result.objects and result.latency_ms == pytest.approx(result.predict_ms + result.extract_ms)
        else:
            assert split_detector.calls == i + 1  # a detection frame's output is the detector's
        if i % 2:  # odd frames are corrected now, even ones by the next localize
            assert split.correct() is (result if result.used_tracking else None)
        assert [o.track_id for o in result.objects] == [o.track_id for o in reference.objects]
        assert np.allclose([o.center_m for o in result.objects], [o.center_m for o in reference.objects])
    assert split_detector.calls == 8 and split.correct() is None
    assert [r.used_tracking for r in stepped[4:7:2]] == [True, True]  # even tracking frames were corrected late


def test_detection_mode_never_uses_the_tracker():
    centers = [(5.0 + 1.0 * i, 0.0) for i in range(6)]
    config = dataclasses.replace(PerceptionConfig(), mode="detection")
    localizer = HybridLocalizer(config, detector=ScriptedDetector(centers))
    results = [localizer.step(frame_at(i)) for i in range(6)]
    assert not any(r.used_tracking for r in results)
    assert len({r.objects[0].track_id for r in results}) == 1


def test_objects_are_in_the_world_frame():
    # The ego drives at 10 m/s behind a car that keeps 5 m ahead: in the world the car moves too.
    centers = [(5.0, 0.0)] * 6
    localizer = HybridLocalizer(PerceptionConfig(), detector=ScriptedDetector(centers))
    results = [localizer.step(frame_at(i, ego_x=1.0 * i)) for i in range(6)]
    assert np.allclose(results[5].objects[0].center_m[:2], [10.0, 0.0], atol=0.2)
    world_points = results[0].objects[0].points_in_world(frame_at(0, ego_x=3.0))
    assert np.allclose(world_points[0], [8.0, 0.0, 0.5])


def test_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="mode"):
        HybridLocalizer(dataclasses.replace(PerceptionConfig(), mode="magic"))


def test_scoring_counts_visible_vehicles_and_matches():
    source = BoxWorldSource(seed=3, vehicles=8, cavs=1, frames=2)
    frame = source.frame(0, 0)
    counts = np.array([len(frame.points_of(v)) for v in frame.truth.vehicle_ids])
    visible = (counts >= 20) & (frame.truth.vehicle_ids != 0)
    perfect = score_frame(frame, frame.truth.centers[visible])
    assert perfect.visible == visible.sum() == perfect.found and np.allclose(perfect.errors_m, 0)
    assert perfect.true_estimates == perfect.estimates
    shifted = score_frame(frame, frame.truth.centers[visible] + [0.5, 0.0, 0.0])
    assert np.allclose(shifted.errors_m, 0.5)
    far = score_frame(frame, frame.truth.centers[visible] + [5.0, 0.0, 0.0])
    assert far.found <= 1 and far.estimates == visible.sum()


def test_bench_runs_the_three_modes_on_box_world():
    source = BoxWorldSource(seed=2, vehicles=12, cavs=2, frames=6)
    summary = bench_localization(source, cavs=2, frames=6)
    for mode in ("detection", "tracking", "hybrid"):
        figures = summary[mode]
        assert figures["recall"] > 0.5 and figures["precision"] > 0.5
        assert figures["loc_error_m_mean"] < (0.8 if mode == "tracking" else 0.4)
    assert summary["hybrid"]["recall_50pts"] >= 0.9
    assert summary["detection"]["tracking_share"] == 0.0
    assert summary["setup"]["scans"] == 12
    assert summary["tracker_only"]["objects"] == 30 and summary["tracker_only"]["time_ms_mean"] > 0


def test_cli_bench_localization_refuses_bad_values():
    import typer

    from launch.cmd_perception import register

    app, bench = typer.Typer(), typer.Typer()
    register(app, bench)
    app.add_typer(bench, name="bench")
    runner = CliRunner()
    assert runner.invoke(app, ["bench", "localization", "--help"]).exit_code == 0
    bad = runner.invoke(app, ["bench", "localization", "--cavs", "0"])
    assert bad.exit_code != 0 and "--cavs" in bad.output
    bad = runner.invoke(app, ["bench", "localization", "--source", "mars"])
    assert bad.exit_code != 0 and "--source" in bad.output
    good = runner.invoke(app, ["bench", "localization", "--source", "boxes", "--cavs", "1", "--frames", "3", "--json"])
    assert good.exit_code == 0, good.output
    assert '"hybrid"' in good.output


class AppearingDetector:
    """One car from the first frame, a second one that comes into view at frame 4."""

    def detect(self, frame, *, background=None):
        cars = [(5.0 + 1.0 * frame.frame, 0.0)] + ([(20.0 - 0.5 * frame.frame, 6.0)] if frame.frame >= 4 else [])
        size = np.array([4.6, 1.8, 1.45])
        return [Detection(np.array([*c, 0.7]), size, 0.0, "sedan", 0.9, np.array([0, 1, 2])) for c in cars]


def test_tracking_mode_reports_predictions_and_finds_vehicles_that_come_into_view_later():
    config = dataclasses.replace(PerceptionConfig(), mode="tracking")
    localizer = HybridLocalizer(config, detector=AppearingDetector())
    results = [localizer.step(frame_at(i)) for i in range(10)]
    assert [r.used_tracking for r in results[:2]] == [False, False] and all(r.used_tracking for r in results[2:])
    for r in results[2:]:
        assert r.latency_ms == pytest.approx(r.predict_ms + r.extract_ms)
        assert all(o.source == "tracking" for o in r.objects)
    assert len(results[3].objects) == 1 and len(results[9].objects) == 2
    late = min(results[9].objects, key=lambda o: abs(o.center_m[1] - 6.0))
    assert np.allclose(late.center_m[:2], [20.0 - 4.5, 6.0], atol=0.3)
