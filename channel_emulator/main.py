"""The channel-emulator process: the 5G uplink between the vehicles and the edge.

Ports:
    subscribes  adamap/vehicle/*/descriptors      VehicleReport (raw uplink)
                adamap/clock                      Tick (stop)
    puts        adamap/cell/{cell}/uplink/{vid}   DeliveredReport (the same bytes + the delay)

Each report's delivery comes from the seeded channel model; reports that arrive together go
through it in one batch. In lock-step the emulator forwards at once with the emulated delay
attached; in real time it holds each message until its delivery time (per-UE order kept), counted
from the report's arrival on the monotonic clock (see `RealTime`). It can be the Zenoh router
itself (`--listen`). Every message is logged: vehicle, frame, bytes, SINR, rate, delay parts,
lost or not.
"""

from __future__ import annotations

import collections
import gc
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from adamap import keys
from adamap.channel.model import ChannelModel, Delivery, Message
from adamap.channel.delayline import DelayLine
from adamap.records import JsonLines
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport, SchemaError, Tick
from channel_emulator.routing import RoutingFields, routing_fields

log = logging.getLogger(__name__)

REALTIME_SUMMARY = "emulator-realtime.json"
"""File in the run folder where a real-time emulator writes `RealTime.lateness()` when it stops."""
IDLE_BATCH = 16
"""Held reports encoded (or logged) per round of the real-time loop while it is idle."""
GC_YOUNG_OBJECTS = 20_000
"""A real-time emulator collects its young garbage when this many objects accumulated (and it is idle)."""
GC_FULL_INTERVAL_S = 30.0
"""... and everything it allocated since it started serving, at most this often (it is idle then too)."""
GC_LEAD_S = 5e-3
"""Garbage is collected only when no report is due within this."""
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
    vehicle_id: int
    """The sending vehicle."""
    frame: int
    """The report's frame."""
    payload: bytes
    """The report's bytes, forwarded untouched."""
    delivery: Delivery
    """What the channel model did to it."""
    sent_s: float
    """When it entered the radio."""
    wire: bytes | None = None
    """The encoded DeliveredReport, once `Emulator.finish` made it."""
    logged: bool = False
    """Whether `Emulator.log` wrote its line."""


@dataclass
class Emulator:
    """The routing logic, apart from the transport: report bytes in, DeliveredReport bytes out.

    `admit_batch` does what the delivery times of reports that arrived together depend on: their
    headers, checked as `VehicleReport.decode_header` checks them (see `routing`; the edge reads
    the descriptors), and one channel-model call.
    `finish` encodes a report's DeliveredReport and `log` writes its line, which the real-time
    loop does while the report is held, or after it went out. `admit` is `admit_batch` of one
    report; `route` is admit, finish and log at once.
    """

    model: ChannelModel
    refusals: Refusals
    messages: JsonLines | None = None
    delivered: int = 0
    lost: int = 0
    _keys: dict = field(default_factory=dict, repr=False)
    """Raw and delivered keys by vehicle and cell, spelled once (`keys` validates each segment)."""

    def route(self, key: str, payload: bytes, *, sent_s: float | None = None) -> tuple[float, str, bytes] | None:
        """(deliver_at_s, delivered key, delivered bytes) for one raw report, or None if refused.

        `sent_s` None (lock-step): the report enters the radio when its vehicle's compute is
        done, at its sensing stamp plus its measured compute time.
        """
        routed = self.admit(key, payload, sent_s=sent_s)
        if routed is None:
            return None
        wire = self.finish(routed)
        self.log(routed)
        return routed.deliver_at_s, routed.key, wire

    def admit(self, key: str, payload: bytes, *, sent_s: float | None = None) -> Routed | None:
        """Check the header and run the channel model; None (refused and counted) if bad."""
        return self.admit_batch([(key, payload, sent_s)])[0]

    def admit_batch(self, items: list[tuple[str, bytes, float | None]]) -> list[Routed | None]:
        """`admit` for reports (key, payload, sent_s) that arrived together: one channel-model call.

        The result is what admitting them one by one in this order gives (see `ChannelModel.deliver_batch`).
        """
        fields = [self._fields(key, payload) for key, payload, _ in items]
        valid = [i for i, f in enumerate(fields) if f is not None]
        messages = []
        for i in valid:
            f, sent_s = fields[i], items[i][2]
            messages.append(Message(ue_id=f.vehicle_id, size_bytes=len(items[i][1]), position_m=f.position_m, speed_mps=f.speed_mps,
                                    sent_s=sent_time_s(f.stamp_ns, f.compute_ms) if sent_s is None else sent_s))
        routed: list[Routed | None] = [None] * len(items)
        for i, message, delivery in zip(valid, messages, self.model.deliver_batch(messages, 0.0) if messages else []):
            self.lost += delivery.lost
            self.delivered += not delivery.lost
            routed[i] = Routed(delivery.deliver_at_s, self._key(keys.delivered_uplink, delivery.cell_id, delivery.ue_id),
                               delivery.ue_id, fields[i].frame, items[i][1], delivery, message.sent_s)
        return routed

    def _fields(self, key: str, payload: bytes) -> RoutingFields | None:
        """The report's routing fields, or None (refused and counted)."""
        try:
            fields = routing_fields(payload)
        except SchemaError as error:
            self.refusals.refuse(key, str(error), size_bytes=len(payload))
            return None
        if self._key(keys.vehicle_descriptors, fields.vehicle_id) != key:
            self.refusals.refuse(key, f"report of vehicle {fields.vehicle_id} on another vehicle's key", size_bytes=len(payload))
            return None
        return fields

    def _key(self, spell, *segments) -> str:
        key = self._keys.get((spell, *segments))
        if key is None:
            key = self._keys[(spell, *segments)] = spell(*segments)
        return key

    def finish(self, routed: Routed) -> bytes:
        """The DeliveredReport bytes of `routed` (made once)."""
        if routed.wire is None:
            delivery = routed.delivery
            routed.wire = DeliveredReport(
                vehicle_id=routed.vehicle_id, frame=routed.frame, size_bytes=len(routed.payload),
                delay_ms=delivery.delay_ms, delay_parts_ms=_parts(delivery), sinr_db=float(delivery.sinr_db),
                rate_bps=float(min(delivery.rate_bps, 1e12)), lost=delivery.lost,
                report=b"" if delivery.lost else routed.payload, cell_id=delivery.cell_id,
            ).encode()
        return routed.wire

    def log(self, routed: Routed) -> None:
        """Write the message's line to the message log (once)."""
        if self.messages is None or routed.logged:
            return
        routed.logged = True
        delivery = routed.delivery
        self.messages.write({
            "vehicle_id": routed.vehicle_id, "frame": routed.frame, "size_bytes": len(routed.payload),
            "sent_s": routed.sent_s, "sinr_db": delivery.sinr_db, "rate_bps": min(delivery.rate_bps, 1e12),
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


def run(bus, emulator: Emulator, *, clock: str, poll_s: float = 0.05) -> dict | None:
    """Serve until a stop tick arrives; in real time, returns `RealTime.lateness()`."""
    raw = bus.subscribe(keys.all_vehicle_descriptors())
    ticks = bus.subscribe(keys.clock())
    lateness = None
    if clock == "lockstep":
        _serve_lockstep(bus, emulator, raw, ticks, poll_s=poll_s)
    else:
        loop = RealTime(bus, emulator)
        loop.serve(raw, ticks, poll_s=poll_s)
        lateness = loop.lateness()
        log.info("real time: %d reports put out, late by p50 %.3f ms, p99 %.3f ms, max %.3f ms; %d admissions of %.1f reports",
                 lateness["reports"], lateness["late_ms"]["p50"], lateness["late_ms"]["p99"], lateness["late_ms"]["max"],
                 lateness["admissions"], lateness["reports_per_admission"])
    log.info("emulator stops: %d delivered, %d lost, %d refused", emulator.delivered, emulator.lost, emulator.refusals.total)
    return lateness


def _serve_lockstep(bus, emulator: Emulator, raw, ticks, *, poll_s: float) -> None:
    """Forward each report at once, the emulated delay attached."""
    while not _stopped(ticks, emulator.refusals):
        sample = raw.get(timeout_s=poll_s)
        items = ([sample] if sample else []) + raw.drain()
        for routed in emulator.admit_batch([(item.key, item.payload, None) for item in items]):
            if routed is not None:
                bus.put(routed.key, emulator.finish(routed))
                emulator.log(routed)


class RealTime:
    """The real-time loop: one thread holds the reports in a heap and puts each out when due.

    A report enters the radio when its sample arrived (the transport's monotonic stamp, taken on
    Zenoh's callback thread), so the time spent decoding and modelling it is inside its emulated
    delay, not added to it. That stamp needs the interpreter, so while reports are arriving the
    loop leaves it free: arrivals wait in `pending` until the inbox has been quiet for `quiet_s`
    (a frame's burst is over) or until admitting them is due, `guard_s` plus their estimated
    admission time before the earliest of them could be delivered (`ChannelModel.min_delay_ms`).
    Then they are admitted in one batch (headers and one channel-model call, which fix their
    delivery times). Reports due are put out first; encoding a held report (earliest due
    first) waits until nothing is pending or due within `lead_s`, and a report due before that is
    encoded as it goes out; its log line is written after it went out, when the loop is idle.
    Between events the loop sleeps on the inbox.
    """

    def __init__(self, bus, emulator: Emulator, *, lead_s: float = 0.5e-3, quiet_s: float = 0.5e-3, guard_s: float = 2e-3,
                 clock_s=time.monotonic):
        self.bus, self.emulator, self.clock_s = bus, emulator, clock_s
        self.lead_s, self.quiet_s, self.guard_s = lead_s, quiet_s, guard_s
        self.line = DelayLine()
        self.pending: list = []
        """Samples arrived and not admitted yet, oldest first."""
        self.unfinished: list[Routed] = []
        """Held reports not encoded yet, by delivery time (latest first: the next is popped)."""
        self.unlogged: collections.deque[Routed] = collections.deque()
        """Reports out (or dropped at the stop) whose log line is not written yet."""
        self.late_s: collections.deque[float] = collections.deque(maxlen=100_000)
        """How late the latest reports went out against their delivery times (this process's clock)."""
        self.admissions = 0
        """Batches admitted so far."""
        self.admitted = 0
        """Samples admitted so far (refused ones included)."""
        self._earliest_due_s = math.inf
        self._full_gc_s = clock_s()
        self._admit_s_per_report = 1e-4
        """Running estimate of the admission time of one report in a batch."""

    def serve(self, raw, ticks, *, poll_s: float) -> None:
        """Serve until a stop tick arrives; reports still pending or held then are logged, not delivered."""
        while not _stopped(ticks, self.emulator.refusals):
            self.put_due()
            self.hold(raw.drain())
            if not self.pending or self.clock_s() < self.admit_by_s():
                if self.idle_work(raw):
                    continue
                now_s, due_s = self.clock_s(), self.line.next_due_s()
                wake_s = min(now_s + poll_s, math.inf if due_s is None else due_s, self.admit_by_s() if self.pending else math.inf)
                item = raw.get(timeout_s=max(0.0, wake_s - now_s))
                if item is not None:
                    self.hold([item])
                continue
            self.admit()
        self.admit()
        for routed in [*self.unfinished, *self.line.pop_due(math.inf)]:
            self.emulator.finish(routed)
            self.emulator.log(routed)
        while self.unlogged:
            self.emulator.log(self.unlogged.popleft())

    def idle_work(self, raw) -> bool:
        """Encode held reports (earliest due first), or else log ones that went out, or else collect
        garbage, while nothing is pending, arriving or due within `lead_s` (at most IDLE_BATCH
        reports a call); False when there was nothing to do now."""
        done = False
        for _ in range(IDLE_BATCH):
            now_s, due_s = self.clock_s(), self.line.next_due_s()
            if self.pending or len(raw) or (due_s is not None and due_s - now_s <= self.lead_s):
                return done
            if self.unfinished:
                self.emulator.finish(self.unfinished.pop())
            elif self.unlogged:
                self.emulator.log(self.unlogged.popleft())
            else:
                return done or ((due_s is None or due_s - now_s > GC_LEAD_S) and self._collect_garbage(now_s))
            done = True
        return done

    def _collect_garbage(self, now_s: float) -> bool:
        """Collect the young generations, or everything allocated since serving began (see `main`)."""
        if now_s - self._full_gc_s > GC_FULL_INTERVAL_S:
            self._full_gc_s = now_s
            gc.collect()
            return True
        if gc.get_count()[0] >= GC_YOUNG_OBJECTS:
            gc.collect(1)
            return True
        return False

    def hold(self, items: list) -> None:
        """Keep arrived samples for the next admission."""
        for item in items:
            self.pending.append(item)
            bound_s = self.emulator.model.min_delay_ms(len(item.payload)) * 1e-3
            self._earliest_due_s = min(self._earliest_due_s, item.received_ns * 1e-9 + bound_s)

    def admit_by_s(self) -> float:
        """When the pending samples must be admitted: the inbox quiet, or in time for the earliest due."""
        in_time_s = self._earliest_due_s - self.guard_s - len(self.pending) * self._admit_s_per_report
        return min(self.pending[-1].received_ns * 1e-9 + self.quiet_s, in_time_s)

    def admit(self) -> None:
        """Route the pending samples (one batch) and hold each report until its delivery time."""
        if not self.pending:
            return
        items, self.pending, self._earliest_due_s = self.pending, [], math.inf
        start_s = self.clock_s()
        for routed in self.emulator.admit_batch([(item.key, item.payload, item.received_ns * 1e-9) for item in items]):
            if routed is not None:
                routed.deliver_at_s = self.line.push(ue_id=routed.vehicle_id, deliver_at_s=routed.deliver_at_s, payload=routed)
                self.unfinished.append(routed)
        self.unfinished.sort(key=lambda routed: -routed.deliver_at_s)
        self.admissions, self.admitted = self.admissions + 1, self.admitted + len(items)
        per_report_s = (self.clock_s() - start_s) / len(items)
        self._admit_s_per_report = 0.8 * self._admit_s_per_report + 0.2 * per_report_s

    def lateness(self) -> dict:
        """How late the reports went out against their delivery times (count, p50, p99, max in ms),
        and the admissions: batches and reports per batch."""
        late_ms = sorted(x * 1e3 for x in self.late_s)
        at = (lambda q: late_ms[min(len(late_ms) - 1, int(q * len(late_ms)))]) if late_ms else (lambda q: float("nan"))
        return {"reports": len(late_ms), "late_ms": {"p50": at(0.5), "p99": at(0.99), "max": at(1.0)},
                "admissions": self.admissions, "reports_per_admission": self.admitted / max(1, self.admissions)}

    def put_due(self) -> None:
        """Put out every held report whose delivery time has come."""
        for routed in self.line.pop_due(self.clock_s()):
            self.bus.put(routed.key, self.emulator.finish(routed))
            self.late_s.append(self.clock_s() - routed.deliver_at_s)
            self.unlogged.append(routed)


def _stopped(ticks, refusals: Refusals) -> bool:
    for item in ticks.drain():
        tick = refusals.decode(Tick, item.key, item.payload)
        if tick is not None and tick.stop:
            return True
    return False


def _realtime_process() -> None:
    """Interpreter settings of a real-time emulator process.

    Zenoh's callback thread, which stamps each arrival, gets the interpreter within
    REALTIME_SWITCH_INTERVAL_S; and the cyclic garbage collector, whose full collections of a
    process with numpy, scipy and Zenoh loaded stopped it for 100-300 ms here, runs only when the
    loop is idle (`RealTime.idle_work`), over what was allocated since it started (the rest is
    frozen). Reference counting frees the per-report objects, which hold no cycles.
    """
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    gc.collect()
    gc.freeze()
    gc.disable()


def main(config, transport, *, run_dir=None, clock: str = "lockstep") -> None:
    """Open the transport (router or client) and serve; `config` is the resolved AdaMapConfig."""
    from adamap.transport import Bus

    refusals = Refusals("emulator", run_dir)
    messages = JsonLines(f"{run_dir}/emulator-messages.jsonl") if run_dir else None
    emulator = Emulator(ChannelModel(config.channel), refusals, messages)
    if clock != "lockstep":
        _realtime_process()
    with Bus(transport) as bus:
        bus.declare_token(keys.records("emulator"))
        lateness = run(bus, emulator, clock=clock)
    if run_dir and lateness is not None:
        Path(run_dir, REALTIME_SUMMARY).write_text(json.dumps(lateness))
    if messages is not None:
        messages.close()
    refusals.close()
