"""ChannelModel: per-message delays, their components, determinism and lock-step = real-time."""

import dataclasses

import numpy as np
import pytest

from adamap.channel.model import ChannelModel, Message
from adamap.config import ChannelConfig


def _median_delay_ms(config, *, size_bytes, distance_m, ues=120):
    model = ChannelModel(config)
    delays = []
    for ue in range(ues):
        angle = 2 * np.pi * ue / ues
        position = (distance_m * np.cos(angle), distance_m * np.sin(angle))
        delays.append(model.deliver(ue_id=ue, size_bytes=size_bytes, position_m=position, speed_mps=10.0, now_s=0.0).delay_ms)
    return float(np.median(delays))


def test_delay_grows_with_payload():
    config = ChannelConfig()
    delays = [_median_delay_ms(config, size_bytes=size, distance_m=100.0) for size in (1000, 10000, 50000)]
    assert delays[0] < delays[1] < delays[2]
    # 200 kHz carries at most 7.41 bit/s/Hz: 50 kB cannot go faster than 270 ms.
    assert delays[2] > 50000 * 8 / (7.4063 * 200e3) * 1e3


def test_delay_grows_with_distance():
    config = ChannelConfig()
    delays = [_median_delay_ms(config, size_bytes=10000, distance_m=d) for d in (30.0, 400.0, 1200.0)]
    assert delays[0] < delays[1] < delays[2]


def test_components_add_up_and_are_non_negative():
    model = ChannelModel(ChannelConfig())
    for step in range(50):
        d = model.deliver(ue_id=3, size_bytes=4000 + 100 * step, position_m=(80.0 + step, 20.0), speed_mps=8.0, now_s=0.05 * step)
        parts = [d.access_ms, d.queue_ms, d.transmission_ms, d.harq_ms, d.backhaul_ms]
        assert min(parts) >= 0
        assert sum(parts) == pytest.approx(d.delay_ms, abs=1e-6)
        assert d.deliver_at_s == pytest.approx(0.05 * step + d.delay_ms / 1e3)
        assert d.access_ms >= ChannelConfig().access_delay_ms - 1e-9


def test_queueing_behind_the_same_ue():
    model = ChannelModel(ChannelConfig())
    first = model.deliver(ue_id=1, size_bytes=20000, position_m=(50.0, 0.0), speed_mps=5.0, now_s=0.0)
    second = model.deliver(ue_id=1, size_bytes=1000, position_m=(50.0, 0.0), speed_mps=5.0, now_s=0.0)
    other = model.deliver(ue_id=2, size_bytes=1000, position_m=(50.0, 0.0), speed_mps=5.0, now_s=0.0)
    assert second.queue_ms >= first.transmission_ms - 0.5
    assert second.deliver_at_s > first.deliver_at_s - first.harq_ms / 1e3
    assert other.queue_ms == 0.0


def test_harq_follows_the_bler():
    clean = ChannelModel(ChannelConfig(target_bler=0.0))
    noisy = ChannelModel(ChannelConfig(target_bler=0.3))
    kwargs = dict(size_bytes=8000, position_m=(60.0, 0.0), speed_mps=10.0)
    assert all(clean.deliver(ue_id=u, now_s=0.0, **kwargs).harq_ms == 0.0 for u in range(20))
    assert np.mean([noisy.deliver(ue_id=u, now_s=0.0, **kwargs).harq_ms for u in range(20)]) > 5.0
    lossy = ChannelModel(ChannelConfig(target_bler=0.5, max_harq=0))
    assert all(lossy.deliver(ue_id=u, now_s=0.0, **kwargs).lost for u in range(10))


def test_out_of_range_ue_loses_its_messages():
    model = ChannelModel(ChannelConfig())
    far = model.deliver(ue_id=0, size_bytes=1000, position_m=(20000.0, 0.0), speed_mps=1.0, now_s=0.0)
    assert far.lost and far.sinr_db < -10


def test_300_khz_is_faster_than_200_khz():
    narrow = _median_delay_ms(ChannelConfig(bandwidth_hz=200e3), size_bytes=10000, distance_m=150.0)
    wide = _median_delay_ms(ChannelConfig(bandwidth_hz=300e3), size_bytes=10000, distance_m=150.0)
    assert wide < narrow * 0.8


def test_strongest_cell_association():
    config = ChannelConfig(bs_positions=((0.0, 0.0), (300.0, 0.0)))
    model = ChannelModel(config)
    near_second = model.deliver(ue_id=0, size_bytes=100, position_m=(295.0, 0.0), speed_mps=1.0, now_s=0.0)
    near_first = model.deliver(ue_id=1, size_bytes=100, position_m=(5.0, 0.0), speed_mps=1.0, now_s=0.0)
    assert near_second.cell_id == 1 and near_first.cell_id == 0


def test_link_estimate_changes_no_state_and_tracks_deliveries():
    model = ChannelModel(ChannelConfig())
    rate_unknown, sinr_unknown = model.link_estimate(5, (100.0, 0.0))
    model.deliver(ue_id=5, size_bytes=1000, position_m=(100.0, 0.0), speed_mps=1.0, now_s=0.0)
    first = model.link_estimate(5, (100.0, 0.0), 0.1)
    assert model.link_estimate(5, (100.0, 0.0), 0.2) == first
    delivered = model.deliver(ue_id=5, size_bytes=1000, position_m=(100.0, 0.0), speed_mps=1.0, now_s=1.0)
    assert first[1] == pytest.approx(delivered.sinr_db)
    assert 0 < rate_unknown <= 7.4063 * 200e3 and np.isfinite(sinr_unknown)


def _frames(num_ues=30, num_frames=8, seed=0):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-200, 200, (num_ues, 2))
    heading = rng.uniform(0, 2 * np.pi, num_ues)
    sizes = rng.integers(200, 12000, (num_frames, num_ues))
    frames = []
    for f in range(num_frames):
        messages = []
        for u in range(num_ues):
            position = start[u] + 1.0 * f * np.array([np.cos(heading[u]), np.sin(heading[u])])
            messages.append(Message(ue_id=u, size_bytes=int(sizes[f, u]), position_m=tuple(position), speed_mps=10.0, sent_s=0.1 * f + 0.001 * (u % 7)))
        frames.append((0.1 * f, messages))
    return frames


@pytest.mark.parametrize("mode,scheduler", [("dedicated", "round_robin"), ("shared", "round_robin"), ("shared", "proportional_fair")])
def test_lockstep_and_realtime_give_the_same_delays(mode, scheduler):
    bandwidth = 200e3 if mode == "dedicated" else 6e6
    config = ChannelConfig(seed=7, mode=mode, scheduler=scheduler, bandwidth_hz=bandwidth, loss_rate=0.05)
    lockstep, realtime = ChannelModel(config), ChannelModel(config)
    batched, one_by_one = [], []
    frames = _frames()
    for model in (lockstep, realtime):
        for m in frames[0][1]:
            model.attach(ue_id=m.ue_id, position_m=m.position_m, speed_mps=m.speed_mps)
    frames[3][1].append(dataclasses.replace(frames[3][1][4], size_bytes=3000))  # a UE sending twice in a frame
    for now_s, messages in frames:
        batched += lockstep.deliver_batch(messages, now_s)
        for m in messages:
            one_by_one.append(realtime.deliver(ue_id=m.ue_id, size_bytes=m.size_bytes, position_m=m.position_m, speed_mps=m.speed_mps, now_s=m.sent_s))
    assert batched == one_by_one
    assert any(d.lost for d in batched) and any(d.harq_ms > 0 for d in batched)


def test_dedicated_delays_do_not_depend_on_the_order_of_ues():
    config = ChannelConfig(seed=3)
    in_order, shuffled = ChannelModel(config), ChannelModel(config)
    rng = np.random.default_rng(0)
    a, b = {}, {}
    for now_s, messages in _frames():
        for d in in_order.deliver_batch(messages, now_s):
            a.setdefault(d.ue_id, []).append(d)
        for d in shuffled.deliver_batch([messages[i] for i in rng.permutation(len(messages))], now_s):
            b.setdefault(d.ue_id, []).append(d)
    assert a == b


def test_seed_changes_the_draws_and_a_passed_generator_is_used():
    frames = _frames(num_frames=2)
    delays = {}
    for seed in (0, 1):
        model = ChannelModel(ChannelConfig(seed=seed))
        delays[seed] = [d.delay_ms for now, ms in frames for d in model.deliver_batch(ms, now)]
    assert delays[0] != delays[1]
    runs = []
    for _ in range(2):
        model = ChannelModel(ChannelConfig())
        runs.append([d.delay_ms for now, ms in frames for d in model.deliver_batch(ms, now, np.random.default_rng(9))])
    assert runs[0] == runs[1] and runs[0] != delays[0]


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="mode"):
        ChannelModel(dataclasses.replace(ChannelConfig(), mode="mesh"))
    with pytest.raises(ValueError, match="scheduler"):
        ChannelModel(dataclasses.replace(ChannelConfig(), scheduler="fifo"))


def test_min_delay_bounds_every_delay():
    for config in (ChannelConfig(), ChannelConfig(spectral_efficiency="shannon", bandwidth_hz=300e3, target_bler=0.0)):
        model = ChannelModel(config)
        for ue, size in enumerate((0, 10, 500, 2000, 20000)):
            for step in range(30):
                d = model.deliver(ue_id=ue, size_bytes=size, position_m=(5.0 + step, 3.0), speed_mps=5.0, now_s=0.123 + 0.1 * step)
                assert d.delay_ms >= model.min_delay_ms(size) - 1e-9
        assert model.min_delay_ms(2000) == config.access_delay_ms + np.ceil(16000 / (7.4063 * config.bandwidth_hz * 5e-4)) * 0.5 + config.backhaul_delay_ms
