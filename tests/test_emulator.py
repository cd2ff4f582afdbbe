"""The channel-emulator process logic: routing, refusals, lock-step and real-time forwarding."""

import threading
import time

import numpy as np

from adamap import keys
from adamap.channel.model import ChannelModel
from adamap.config import ChannelConfig
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport, Tick
from adamap.testing import MemoryBus
from adamap.testing.messages import sample_report
from channel_emulator.main import Emulator, run


def _emulator(tmp_path=None, **changes):
    return Emulator(ChannelModel(ChannelConfig(**changes)), Refusals("emulator", tmp_path))


def test_route_carries_the_same_bytes_and_the_delay():
    emulator = _emulator()
    report = sample_report(np.random.default_rng(0), objects=5, vehicle_id=3, frame=2)
    payload = report.encode()
    deliver_at_s, key, message = emulator.route(keys.vehicle_descriptors(3), payload)
    delivered = DeliveredReport.decode(message)
    assert key == keys.delivered_uplink(0, 3)
    assert delivered.report == payload and delivered.size_bytes == len(payload)
    assert delivered.delay_ms > 0
    assert abs(sum(delivered.delay_parts_ms.values()) - delivered.delay_ms) < 1e-6
    sent_s = report.stamp_ns * 1e-9 + report.timings_ms["compute_ms"] * 1e-3
    assert abs((deliver_at_s - sent_s) * 1e3 - delivered.delay_ms) < 1e-6


def test_bigger_reports_take_longer():
    delays = []
    for objects in (1, 60):  # the same vehicle at the same pose and time; only the size differs
        report = sample_report(np.random.default_rng(1), objects=1, vehicle_id=4)
        report.objects = report.objects * objects
        emulator = _emulator()
        delays.append(DeliveredReport.decode(emulator.route(keys.vehicle_descriptors(4), report.encode())[2]).delay_ms)
    assert delays[1] > delays[0]


def test_bad_and_spoofed_reports_are_refused_and_counted(tmp_path):
    emulator = _emulator(tmp_path)
    assert emulator.route(keys.vehicle_descriptors(1), b"\x93garbage") is None
    payload = sample_report(np.random.default_rng(2), vehicle_id=1).encode()
    assert emulator.route(keys.vehicle_descriptors(2), payload) is None
    assert emulator.refusals.total == 2
    emulator.refusals.close()
    assert len((tmp_path / "refused.jsonl").read_text().splitlines()) == 2


def test_forced_losses_are_forwarded_as_lost():
    emulator = _emulator(loss_rate=1.0)
    payload = sample_report(np.random.default_rng(3), vehicle_id=6).encode()
    message = DeliveredReport.decode(emulator.route(keys.vehicle_descriptors(6), payload)[2])
    assert message.lost and message.report == b""
    assert emulator.lost == 1


def _serve(bus, emulator, clock):
    thread = threading.Thread(target=run, args=(bus, emulator), kwargs={"clock": clock, "poll_s": 0.01}, daemon=True)
    thread.start()
    time.sleep(0.05)
    return thread


def test_lockstep_forwards_at_once_and_realtime_holds():
    rng = np.random.default_rng(4)
    payload = sample_report(rng, objects=20, vehicle_id=7).encode()
    for clock in ("lockstep", "realtime"):
        with MemoryBus() as bus:
            out = bus.subscribe(keys.cell_delivered_uplink(0))
            thread = _serve(bus, _emulator(), clock)
            sent = time.monotonic_ns()
            bus.put(keys.vehicle_descriptors(7), payload)
            got = out.get(timeout_s=5)
            held_ms = (got.received_ns - sent) / 1e6
            delay_ms = DeliveredReport.decode(got.payload).delay_ms
            bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="t", stop=True).encode())
            thread.join(5)
            assert not thread.is_alive()
            if clock == "realtime":
                assert held_ms >= delay_ms * 0.9
            else:
                assert held_ms < delay_ms  # forwarded at once: the delay only travels with it
