"""The channel-emulator process: the 5G uplink between the vehicles and the edge.

Ports:
    subscribes  adamap/vehicle/*/descriptors      VehicleReport (raw uplink)
                adamap/clock                      Tick (stop)
                adamap/map/updates                MapUpdate (with [channel] downlink)
    declares    adamap/presence/emulator          liveliness token, once subscribed
    puts        adamap/cell/{cell}/uplink/{vid}   DeliveredReport (the same bytes + the delay)
                adamap/cell/{cell}/downlink/map/updates
                                                  DeliveredMapUpdate (with [channel] downlink)

Each report's delivery comes from the seeded channel model; reports that arrive together go
through it in one batch. In lock-step the emulator forwards at once with the emulated delay
attached; in real time it holds each message until its delivery time (per-UE order kept), counted
from the report's arrival, the moment the Zenoh router took it in (see `RealTime`). It can be the
Zenoh router itself (`--listen`). In real time it asks for real-time CPU scheduling
(`channel_emulator.scheduling`). Every message is logged: vehicle, frame, bytes, SINR, rate,
delay parts, lost or not. With `[channel] downlink` it also carries each map update of the edge
to the vehicles: one broadcast per cell (`adamap.channel.downlink`), forwarded at once with its
delay in lock-step, held until it is through in real time, each logged.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import sys
from pathlib import Path

from adamap import keys
from adamap.refusals import Refusals
from adamap.schema import Tick
from channel_emulator.admission import AdmissionProcess
from channel_emulator.emulator import Emulator, make_emulator
from channel_emulator.realtime import RealTime
from channel_emulator.scheduling import real_time

__all__ = ["PORTS", "REALTIME_SUMMARY", "Emulator", "RealTime", "main", "run"]

log = logging.getLogger(__name__)

DOWNLINK_MESSAGES = "emulator-downlink.jsonl"
"""File in the run folder where the emulator logs each map update's broadcast in each cell (`[channel] downlink`)."""
REALTIME_SUMMARY = "emulator-realtime.json"
"""File in the run folder where a real-time emulator writes `RealTime.lateness()` and the CPU
scheduling it ran under (`scheduling`) when it stops."""
REALTIME_SWITCH_INTERVAL_S = 2e-4
"""The GIL switch interval of a real-time emulator process (Python's default is 5 ms): Zenoh's
callback thread (the clock's ticks) gets the interpreter within this while the loop works."""

PORTS = {
    "subscribes": {keys.all_vehicle_descriptors(): "VehicleReport", keys.clock(): "Tick", keys.map_updates(): "MapUpdate"},
    "puts": {keys.delivered_uplink("{cell}", "{vid}"): "DeliveredReport", keys.delivered_map_updates("{cell}"): "DeliveredMapUpdate"},
    "tokens": {keys.emulator_presence(): "liveliness"},
}


def run(bus, emulator: Emulator, *, clock: str, poll_s: float = 0.05, admissions: AdmissionProcess | None = None) -> dict | None:
    """Serve until a stop tick arrives; in real time (admitting in `admissions`, or in an admission
    process of its own), returns `RealTime.lateness()`."""
    raw = bus.subscribe(keys.all_vehicle_descriptors(), queued=clock != "lockstep")
    ticks = bus.subscribe(keys.clock())
    updates = bus.subscribe(keys.map_updates()) if emulator.downlink is not None else None
    bus.declare_token(keys.emulator_presence())  # subscribed: the vehicles send their poses again
    lateness = None
    if clock == "lockstep":
        _serve_lockstep(bus, emulator, raw, ticks, updates, poll_s=poll_s)
    else:
        loop = RealTime(bus, emulator, admissions=admissions)
        loop.serve(raw, ticks, poll_s=poll_s, stopped=stopped, updates=updates)
        lateness = loop.lateness()
        late = lateness["late_ms"] or {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
        log.info("real time: %d reports put out, late by p50 %.3f ms, p99 %.3f ms, max %.3f ms; %d admissions of %.1f reports",
                 lateness["reports"], late["p50"], late["p99"], late["max"], lateness["admissions"], lateness["reports_per_admission"])
    log.info("emulator stops: %d delivered, %d lost, %d refused; %d map updates broadcast", emulator.delivered, emulator.lost,
             emulator.refusals.total, emulator.broadcasts)
    return lateness


def _serve_lockstep(bus, emulator: Emulator, raw, ticks, updates=None, *, poll_s: float) -> None:
    """Forward each report at once, the emulated delay attached (and, with `updates`, each map update
    to every cell's vehicles, the downlink's delay attached)."""
    while not stopped(ticks, emulator.refusals):
        sample = raw.get(timeout_s=poll_s)
        items = ([sample] if sample else []) + raw.drain()
        for routed in emulator.admit_batch([(item.key, item.payload, None) for item in items]):
            if routed is not None:
                bus.put(routed.key, emulator.finish(routed))
                emulator.log(routed)
        for item in updates.drain() if updates is not None else ():
            for cast in emulator.broadcast(item.key, item.payload):
                bus.put(cast.key, cast.wire)


def stopped(ticks, refusals: Refusals) -> bool:
    """Whether a stop tick arrived on `ticks` (bad ticks are refused and counted)."""
    for item in ticks.drain():
        tick = refusals.decode(Tick, item.key, item.payload)
        if tick is not None and tick.stop:
            return True
    return False


def _realtime_process() -> None:
    """Interpreter settings of a real-time emulator process.

    Zenoh's callback thread (ticks; the reports wait in Zenoh's own queue) gets the interpreter
    within REALTIME_SWITCH_INTERVAL_S; and the cyclic garbage collector, whose full collections of a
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
    messages_path = f"{run_dir}/emulator-messages.jsonl" if run_dir else None
    downlink_path = f"{run_dir}/{DOWNLINK_MESSAGES}" if run_dir and config.channel.downlink else None
    realtime = clock != "lockstep"
    emulator = make_emulator(config.channel, refusals, None if realtime else messages_path, None if realtime else downlink_path)
    messages = emulator.messages  # (in real time, the admissions write the logs)
    with contextlib.ExitStack() as stack:
        admissions, scheduling = None, None
        if realtime:  # (started before the transport, so that it is up before any report can arrive)
            scheduling = real_time(config.channel.realtime_priority)  # (first: the admission process and Zenoh's threads inherit it)
            log.info("real time: the emulator runs under %s scheduling", scheduling)
            admissions = stack.enter_context(AdmissionProcess(config.channel, messages_path=messages_path,
                                                              downlink_path=downlink_path))
            _realtime_process()
        bus = stack.enter_context(Bus(transport))
        bus.declare_token(keys.records("emulator"))
        lateness = run(bus, emulator, clock=clock, admissions=admissions)
    if run_dir and lateness is not None:
        Path(run_dir, REALTIME_SUMMARY).write_text(json.dumps({**lateness, "scheduling": scheduling}))
    for log_file in (messages, emulator.downlink_messages):
        if log_file is not None:
            log_file.close()
    refusals.close()

