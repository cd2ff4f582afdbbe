"""The emulated downlink of the map updates (`[channel] downlink`): one broadcast per cell, through
when its farthest vehicle has it, forwarded at once in lock-step and held in real time."""

import dataclasses
import threading
import time

import numpy as np
import pytest

from adamap import keys
from adamap.channel.downlink import CellBroadcasts, downlink_config
from adamap.config import ChannelConfig
from adamap.refusals import Refusals
from adamap.schema import DeliveredMapUpdate, Tick
from adamap.testing import MemoryBus
from adamap.testing.messages import sample_report, sample_update
from channel_emulator.emulator import make_emulator
from channel_emulator.main import run
from vehicle_agent.main import DeliveredUpdates

DOWNLINK = ChannelConfig(downlink=True)


def test_the_downlink_is_the_uplink_model_turned_around():
    config = downlink_config(ChannelConfig(seed=4, downlink_bandwidth_hz=2e6, downlink_power_dbm=35.0))
    assert (config.bandwidth_hz, config.ue_power_dbm, config.noise_figure_db, config.access_delay_ms) == (2e6, 35.0, 9.0, 0.5)
    assert config.mode == "dedicated" and config.seed != 4 and not config.downlink


def test_a_broadcast_is_through_when_its_farthest_vehicle_has_it():
    casts = CellBroadcasts(DOWNLINK)
    for vehicle, x in ((1, 30.0), (2, 120.0), (3, 20000.0)):  # vehicle 3 is out of range: it never gets it
        casts.see(vehicle, position_m=(x, 5.0), speed_mps=10.0, cell_id=0, sent_s=0.9)
    small, big = casts.send(2_000, sent_s=1.0), casts.send(200_000, sent_s=2.0)
    for (cast,), size in ((small, 2_000), (big, 200_000)):
        assert cast.cell_id == 0 and cast.vehicles == 3 and not cast.lost
        assert cast.delivery.ue_id in (1, 2) and not cast.delivery.lost  # the later of the two that receive it
        assert cast.delivery.delay_ms >= casts.model.min_delay_ms(size) - 1e-9
    assert big[0].delivery.delay_ms > small[0].delivery.delay_ms
    alone = CellBroadcasts(DOWNLINK)
    alone.see(7, position_m=(20000.0, 0.0), speed_mps=1.0, cell_id=0, sent_s=0.0)
    assert alone.send(1_000, sent_s=0.0)[0].lost
    assert alone.send(1_000, sent_s=2.5) == []  # vehicle 7 has sent nothing for 2.5 s: gone


def test_each_cell_broadcasts_to_its_own_vehicles():
    config = dataclasses.replace(DOWNLINK, bs_positions=((-150.0, 0.0), (150.0, 0.0)))
    casts = CellBroadcasts(config)
    for vehicle, (x, cell) in enumerate(((-140.0, 0), (-120.0, 0), (130.0, 1))):
        casts.see(vehicle, position_m=(x, 0.0), speed_mps=5.0, cell_id=cell, sent_s=0.0)
    assert [(c.cell_id, c.vehicles) for c in casts.send(5_000, sent_s=0.0)] == [(0, 2), (1, 1)]
    assert casts.listeners(0) == [0, 1]


def _reports(rng, vehicles, frame=0):
    return [(keys.vehicle_descriptors(v), sample_report(rng, objects=2, vehicle_id=v, frame=frame).encode(), None) for v in vehicles]


def test_lockstep_sends_an_update_when_the_frame_is_done_at_the_edge(tmp_path):
    rng = np.random.default_rng(1)
    emulator = make_emulator(DOWNLINK, Refusals("emulator"), downlink_path=str(tmp_path / "downlink.jsonl"))
    routed = emulator.admit_batch(_reports(rng, range(4)))
    update = sample_update(rng)
    update.frame, update.stamp_ns, update.edge_ms = 0, 0, 12.0  # (sensed no later than its reports)
    payload = update.encode()
    (cast,) = emulator.broadcast(keys.map_updates(), payload)
    message = DeliveredMapUpdate.decode(cast.wire)
    assert cast.key == keys.delivered_map_updates(0) and message.update == payload and message.vehicles == 4
    sent_s = max(r.deliver_at_s for r in routed) + 12.0e-3  # the frame's last report in, plus the edge's work
    assert cast.deliver_at_s == pytest.approx(sent_s + message.delay_ms * 1e-3)
    assert message.delay_ms >= emulator.downlink.model.min_delay_ms(len(payload)) - 1e-9
    emulator.downlink_messages.close()
    assert len((tmp_path / "downlink.jsonl").read_text().splitlines()) == 1
    assert emulator.broadcast(keys.map_updates(), b"\x92junk") == [] and emulator.refusals.total == 1


def _serve(bus, emulator, clock):
    thread = threading.Thread(target=run, args=(bus, emulator), kwargs={"clock": clock, "poll_s": 0.01}, daemon=True)
    thread.start()
    time.sleep(0.05)
    return thread


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_the_emulator_carries_map_updates_to_the_cells(clock):
    rng = np.random.default_rng(2)
    with MemoryBus() as bus:
        out = bus.subscribe(keys.all_delivered_map_updates())
        uplink = bus.subscribe(keys.cell_delivered_uplink(0))
        emulator = make_emulator(DOWNLINK, Refusals("emulator"))
        thread = _serve(bus, emulator, clock)
        for key, payload, _ in _reports(rng, range(3)):
            bus.put(key, payload)
        assert all(uplink.get(timeout_s=10) for _ in range(3))  # the cell knows its vehicles now
        update = sample_update(rng).encode()
        sent = time.monotonic_ns()
        bus.put(keys.map_updates(), update)
        got = out.get(timeout_s=10)
        bus.put(keys.map_updates(), b"not an update")
        time.sleep(0.1)
        bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
        thread.join(10)
    assert not thread.is_alive() and got is not None and emulator.refusals.total == 1  # the bad update
    message = DeliveredMapUpdate.decode(got.payload)
    assert message.update == update and message.vehicles == 3 and got.key == keys.delivered_map_updates(0)
    held_ms = (got.received_ns - sent) / 1e6
    if clock == "realtime":
        assert held_ms >= message.delay_ms * 0.9
    else:  # forwarded at its next look at the updates (the loop polls every 10 ms here): the delay travels with it
        assert held_ms < 500 and message.delay_ms >= emulator.downlink.model.min_delay_ms(len(update)) - 1e-9


def _delivered(update: bytes, *, cell: int, frame: int, ready_ns: int = 0, lost: bool = False) -> bytes:
    return DeliveredMapUpdate(cell_id=cell, frame=frame, vehicles=2, size_bytes=len(update), delay_ms=3.0, delay_parts_ms={},
                              sinr_db=20.0, rate_bps=1e7, lost=lost, update=b"" if lost else update, ready_ns=ready_ns).encode()


def test_a_lockstep_vehicle_applies_an_update_once_the_downlink_delivered_it():
    rng = np.random.default_rng(5)
    first, second = sample_update(rng).encode(), sample_update(rng, kind="delta").encode()
    with MemoryBus() as bus:
        inbox = bus.subscribe(keys.all_delivered_map_updates())
        refusals = Refusals("vehicles")
        delivered = DeliveredUpdates(inbox, refusals, lockstep=True)
        bus.put(keys.delivered_map_updates(0), _delivered(first, cell=0, frame=3, ready_ns=150))
        bus.put(keys.delivered_map_updates(1), _delivered(first, cell=1, frame=3, ready_ns=160))  # the other cell's copy
        bus.put(keys.delivered_map_updates(0), _delivered(second, cell=0, frame=4, ready_ns=250))
        bus.put(keys.delivered_map_updates(0), _delivered(second, cell=0, frame=5, lost=True))
        bus.put(keys.delivered_map_updates(0), b"\x01junk")
        assert delivered.wait_for(4, timeout_s=5)
        delivered.now_ns = 100
        assert delivered.drain() == [] and delivered.newest_arrived >= 4
        delivered.now_ns = 200
        assert [s.payload for s in delivered.drain()] == [first]  # once, though two cells sent it
        delivered.now_ns = 10**9
        assert [s.payload for s in delivered.drain()] == [second]  # the lost one never comes out
    assert delivered.newest_arrived == 5 and refusals.total == 1


def test_in_real_time_a_vehicle_applies_what_arrives():
    update = sample_update(np.random.default_rng(6)).encode()
    with MemoryBus() as bus:
        delivered = DeliveredUpdates(bus.subscribe(keys.all_delivered_map_updates()), Refusals("vehicles"), lockstep=False)
        bus.put(keys.delivered_map_updates(0), _delivered(update, cell=0, frame=1, ready_ns=0))
        assert delivered.wait_for(1, timeout_s=5) and [s.payload for s in delivered.drain()] == [update]
