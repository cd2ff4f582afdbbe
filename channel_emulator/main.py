"""The channel-emulator process: the 5G uplink between the vehicles and the edge.

Ports:
    subscribes  adamap/vehicle/*/descriptors      VehicleReport (raw uplink)
                adamap/clock                      Tick (stop)
    puts        adamap/cell/{cell}/uplink/{vid}   DeliveredReport (the same bytes + the delay)

Each report's delivery comes from the seeded channel model. In lock-step the emulator forwards at
once with the emulated delay attached; in real time it holds each message until its delivery
time (per-UE order kept), counted from the report's arrival on the monotonic clock (see `RealTime`). It can be the Zenoh router itself (`--listen`). Every message is
logged: vehicle, frame, bytes, SINR, rate, delay parts, lost or not.
"""

from __future__ import annotations

import collections
import logging
import math
import sys
import time
from dataclasses import dataclass

from adamap import keys
from adamap.channel.model import ChannelModel, Delivery
from adamap.channel.delayline import DelayLine
from adamap.records import JsonLines
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport, Tick, VehicleReport

log = logging.getLogger(__name__)

REALTIME_SWITCH_INTERVAL_S = 2e-4
"""The GIL switch interval of a real-time emulator process (Python's default is 5 ms): Zenoh's
callback thread, which stamps each arrival, gets the interpreter within this while the loop works."""

PORTS = {
    "subscribes": {keys.all_vehicle_descriptors(): "VehicleReport", keys.clock(): "Tick"},
    "puts": {keys.delivered_uplink("{cell}", "{vid}"): "DeliveredReport"},
}


@dataclass
class Routed:
    """One admitted report between the channel model and its delivered key."""

    deliver_at_s: float
    """When it reaches the edge, on the clock of `sent_s`."""
    key: str
    """The delivered key it goes out on."""
    report: VehicleReport
    """Its header (objects not decoded)."""
    payload: bytes
    """The report's bytes, forwarded untouched."""
    delivery: Delivery
    """What the channel model did to it."""
    sent_s: float
    """When it entered the radio."""
    wire: bytes | None = None
    """The encoded DeliveredReport, once `Emulator.finish` made it."""


@dataclass
class Emulator:
    """The routing logic, apart from the transport: report bytes in, DeliveredReport bytes out.

    `admit` does what a report's delivery time depends on (header decode and the channel model);
    `finish` encodes the DeliveredReport and logs the message, which the real-time loop does while
    the report is held. `route` is the two at once.
    """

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
        routed = self.admit(key, payload, sent_s=sent_s)
        return None if routed is None else (routed.deliver_at_s, routed.key, self.finish(routed))

    def admit(self, key: str, payload: bytes, *, sent_s: float | None = None) -> Routed | None:
        """Decode the header and run the channel model; None (refused and counted) if bad."""
        report = self.refusals.decode(VehicleReport, key, payload, header_only=True)  # the edge reads the rest
        if report is None:
            return None
        if sent_s is None:
            sent_s = sent_time_s(report.stamp_ns, report.timings_ms.get("compute_ms", 0.0))
        if keys.vehicle_descriptors(report.vehicle_id) != key:
            self.refusals.refuse(key, f"report of vehicle {report.vehicle_id} on another vehicle's key", size_bytes=len(payload))
            return None
        velocity = report.ego_velocity_mps
        delivery = self.model.deliver(
            ue_id=report.vehicle_id, size_bytes=len(payload), position_m=(float(report.ego_pose[0]), float(report.ego_pose[1])),
            speed_mps=math.hypot(float(velocity[0]), float(velocity[1])), now_s=sent_s,
        )
        self.lost += delivery.lost
        self.delivered += not delivery.lost
        return Routed(delivery.deliver_at_s, keys.delivered_uplink(delivery.cell_id, report.vehicle_id), report, payload,
                      delivery, sent_s)

    def finish(self, routed: Routed) -> bytes:
        """The DeliveredReport bytes of `routed` (made and logged once)."""
        if routed.wire is None:
            delivery, report = routed.delivery, routed.report
            routed.wire = DeliveredReport(
                vehicle_id=report.vehicle_id, frame=report.frame, size_bytes=len(routed.payload),
                delay_ms=delivery.delay_ms, delay_parts_ms=_parts(delivery), sinr_db=float(delivery.sinr_db),
                rate_bps=float(min(delivery.rate_bps, 1e12)), lost=delivery.lost,
                report=b"" if delivery.lost else routed.payload, cell_id=delivery.cell_id,
            ).encode()
            self._log(report, len(routed.payload), delivery, routed.sent_s)
        return routed.wire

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
    if clock == "lockstep":
        _serve_lockstep(bus, emulator, raw, ticks, poll_s=poll_s)
    else:
        RealTime(bus, emulator).serve(raw, ticks, poll_s=poll_s)
    log.info("emulator stops: %d delivered, %d lost, %d refused", emulator.delivered, emulator.lost, emulator.refusals.total)


def _serve_lockstep(bus, emulator: Emulator, raw, ticks, *, poll_s: float) -> None:
    """Forward each report at once, the emulated delay attached."""
    while not _stopped(ticks, emulator.refusals):
        sample = raw.get(timeout_s=poll_s)
        for item in ([sample] if sample else []) + raw.drain():
            routed = emulator.route(item.key, item.payload)
            if routed:
                bus.put(routed[1], routed[2])


class RealTime:
    """The real-time loop: one thread holds the reports in a heap and puts each out when due.

    A report enters the radio when its sample arrived (the transport's monotonic stamp, taken on
    Zenoh's thread), so the time spent decoding and modelling it is inside its emulated delay,
    not added to it. Reports that arrive together are admitted first (header and model, which
    fix their delivery times), putting out any report that falls due in between; encoding and
    logging wait until nothing is due within `lead_s`, and a report due before it was encoded is
    encoded as it goes out. Between events the loop sleeps on the inbox until the next arrival or
    the next delivery time.
    """

    def __init__(self, bus, emulator: Emulator, *, lead_s: float = 0.5e-3, clock_s=time.monotonic):
        self.bus, self.emulator, self.lead_s, self.clock_s = bus, emulator, lead_s, clock_s
        self.line = DelayLine()
        self.unfinished: collections.deque[Routed] = collections.deque()
        self.late_s: collections.deque[float] = collections.deque(maxlen=100_000)
        """How late the latest reports went out against their delivery times (this process's clock)."""

    def serve(self, raw, ticks, *, poll_s: float) -> None:
        """Serve until a stop tick arrives; reports still held then are logged, not delivered."""
        while not _stopped(ticks, self.emulator.refusals):
            self.put_due()
            arrivals = raw.drain()
            if arrivals:
                for item in arrivals:
                    self.admit(item)
                    self.put_due()
                continue
            due = self.line.next_due_s()
            if self.unfinished and (due is None or due - self.clock_s() > self.lead_s):
                self.emulator.finish(self.unfinished.popleft())
                continue
            timeout = poll_s if due is None else min(poll_s, max(0.0, due - self.clock_s()))
            item = raw.get(timeout_s=timeout)
            if item is not None:
                self.admit(item)
        for routed in self.unfinished:
            self.emulator.finish(routed)
        if self.late_s:
            late_ms = sorted(x * 1e3 for x in self.late_s)
            log.info("real time: %d reports put out, late by p50 %.3f ms, p99 %.3f ms", len(late_ms),
                     late_ms[len(late_ms) // 2], late_ms[min(len(late_ms) - 1, int(0.99 * len(late_ms)))])

    def admit(self, item) -> None:
        """Route one raw sample and hold it until its delivery time."""
        routed = self.emulator.admit(item.key, item.payload, sent_s=item.received_ns * 1e-9)
        if routed is not None:
            routed.deliver_at_s = self.line.push(ue_id=routed.report.vehicle_id, deliver_at_s=routed.deliver_at_s, payload=routed)
            self.unfinished.append(routed)

    def put_due(self) -> None:
        """Put out every held report whose delivery time has come."""
        now_s = self.clock_s()
        for routed in self.line.pop_due(now_s):
            self.bus.put(routed.key, self.emulator.finish(routed))
            self.late_s.append(self.clock_s() - routed.deliver_at_s)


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
    if clock != "lockstep":
        sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    with Bus(transport) as bus:
        bus.declare_token(keys.records("emulator"))
        run(bus, emulator, clock=clock)
    if messages is not None:
        messages.close()
    refusals.close()
