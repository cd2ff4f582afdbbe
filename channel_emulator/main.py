"""The channel-emulator process: the 5G uplink between the vehicles and the edge.

Ports:
    subscribes  adamap/vehicle/*/descriptors      VehicleReport (raw uplink)
                adamap/clock                      Tick (stop)
    puts        adamap/cell/{cell}/uplink/{vid}   DeliveredReport (the same bytes + the delay)

Each report's delivery comes from the seeded channel model. In lock-step the emulator forwards at
once with the emulated delay attached; in real time it holds each message until its delivery
time (per-UE order kept). It can be the Zenoh router itself (`--listen`). Every message is
logged: vehicle, frame, bytes, SINR, rate, delay parts, lost or not.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from adamap import keys
from adamap.channel.model import ChannelModel, Delivery
from adamap.channel.delayline import DelayLine
from adamap.records import JsonLines
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport, Tick, VehicleReport

log = logging.getLogger(__name__)

PORTS = {
    "subscribes": {keys.all_vehicle_descriptors(): "VehicleReport", keys.clock(): "Tick"},
    "puts": {keys.delivered_uplink("{cell}", "{vid}"): "DeliveredReport"},
}


@dataclass
class Emulator:
    """The routing logic, apart from the transport: report bytes in, DeliveredReport bytes out."""

    model: ChannelModel
    refusals: Refusals
    messages: JsonLines | None = None
    delivered: int = 0
    lost: int = 0

    def route(self, key: str, payload: bytes, *, sent_s: float | None = None) -> tuple[float, str, bytes] | None:
        """(deliver_at_s, delivered key, delivered bytes) for one raw report, or None if refused.

        `sent_s` None (lock-step): the report enters the radio when its vehicle's compute is
        done, at its sensing stamp plus its measured compute time.
        """
        report = self.refusals.decode(VehicleReport, key, payload, header_only=True)  # the edge reads the rest
        if report is None:
            return None
        if sent_s is None:
            sent_s = sent_time_s(report.stamp_ns, report.timings_ms.get("compute_ms", 0.0))
        if keys.vehicle_descriptors(report.vehicle_id) != key:
            self.refusals.refuse(key, f"report of vehicle {report.vehicle_id} on another vehicle's key", size_bytes=len(payload))
            return None
        speed = float(np.linalg.norm(report.ego_velocity_mps[:2]))
        delivery = self.model.deliver(
            ue_id=report.vehicle_id, size_bytes=len(payload), position_m=tuple(report.ego_pose[:2]),
            speed_mps=speed, now_s=sent_s,
        )
        self._log(report, len(payload), delivery, sent_s)
        message = DeliveredReport(
            vehicle_id=report.vehicle_id, frame=report.frame, size_bytes=len(payload),
            delay_ms=delivery.delay_ms, delay_parts_ms=_parts(delivery), sinr_db=float(delivery.sinr_db),
            rate_bps=float(min(delivery.rate_bps, 1e12)), lost=delivery.lost,
            report=b"" if delivery.lost else payload, cell_id=delivery.cell_id,
        )
        self.lost += delivery.lost
        self.delivered += not delivery.lost
        return delivery.deliver_at_s, keys.delivered_uplink(delivery.cell_id, report.vehicle_id), message.encode()

    def _log(self, report: VehicleReport, size_bytes: int, delivery: Delivery, sent_s: float) -> None:
        if self.messages is None:
            return
        self.messages.write({
            "vehicle_id": report.vehicle_id, "frame": report.frame, "size_bytes": size_bytes,
            "sent_s": sent_s, "sinr_db": delivery.sinr_db, "rate_bps": min(delivery.rate_bps, 1e12),
            "delay_ms": delivery.delay_ms, **_parts(delivery), "lost": delivery.lost,
            "cell_id": delivery.cell_id, "los": delivery.los,
        })


def _parts(delivery: Delivery) -> dict[str, float]:
    return {
        "access_ms": float(delivery.access_ms), "queue_ms": float(delivery.queue_ms),
        "transmission_ms": float(delivery.transmission_ms), "harq_ms": float(delivery.harq_ms),
        "backhaul_ms": float(delivery.backhaul_ms),
    }


def sent_time_s(report_stamp_ns: int, compute_ms: float) -> float:
    """Lock-step: a report enters the radio when its vehicle's compute is done."""
    return report_stamp_ns * 1e-9 + compute_ms * 1e-3


def run(bus, emulator: Emulator, *, clock: str, poll_s: float = 0.05) -> None:
    """Serve until a stop tick arrives."""
    raw = bus.subscribe(keys.all_vehicle_descriptors())
    ticks = bus.subscribe(keys.clock())
    line = DelayLine()
    while True:
        if _stopped(ticks, emulator.refusals):
            break
        due = line.next_due_s()
        timeout = poll_s if due is None else min(poll_s, max(0.0, due - time.time()))
        sample = raw.get(timeout_s=timeout)
        samples = ([sample] if sample else []) + raw.drain()
        for item in samples:
            if clock == "lockstep":
                routed = emulator.route(item.key, item.payload)
                if routed:
                    bus.put(routed[1], routed[2])
            else:
                routed = emulator.route(item.key, item.payload, sent_s=time.time())
                if routed:
                    line.push(ue_id=keys.vehicle_id_of(routed[1]), deliver_at_s=routed[0], payload=routed[1:])
        if clock != "lockstep":
            for key, payload in line.pop_due(time.time()):
                bus.put(key, payload)
    log.info("emulator stops: %d delivered, %d lost, %d refused", emulator.delivered, emulator.lost, emulator.refusals.total)


def _stopped(ticks, refusals: Refusals) -> bool:
    for item in ticks.drain():
        tick = refusals.decode(Tick, item.key, item.payload)
        if tick is not None and tick.stop:
            return True
    return False


def main(config, transport, *, run_dir=None, clock: str = "lockstep") -> None:
    """Open the transport (router or client) and serve; `config` is the resolved AdaMapConfig."""
    from adamap.transport import Bus

    refusals = Refusals("emulator", run_dir)
    messages = JsonLines(f"{run_dir}/emulator-messages.jsonl") if run_dir else None
    emulator = Emulator(ChannelModel(config.channel), refusals, messages)
    with Bus(transport) as bus:
        bus.declare_token(keys.records("emulator"))
        run(bus, emulator, clock=clock)
    if messages is not None:
        messages.close()
    refusals.close()
