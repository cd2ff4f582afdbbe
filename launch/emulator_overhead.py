"""The channel emulator's own overhead in real time: delivered minus intended time.

A real emulator process (router, real-time clock) forwards a fleet's worth of reports; this
process publishes them at a fixed rate and receives what the emulator delivers. For each message
the intended delivery is its send time plus the emulated delay the emulator attached; the
overhead is what arrives later than that: the hop to the Zenoh router in the emulator process
(whose timestamp is the report's arrival), how late the emulator puts the report out, and the
hop back with the wait for this process's Zenoh callback thread.
The CPU time each process spent per message is reported beside it, since on a shared machine
the overhead mostly says whether the emulator got the CPU it needs, and so are two of its parts:
the hop to the emulator (its arrival stamps, from its message log) and how late the emulator put
the reports out (`RealTime.lateness`); the rest is the hop back.

UEs send either at independent phases (`phases="independent"`, the default: each UE's reports
at its own offset within the frame period, drawn uniformly, as the LiDARs of different vehicles
are not synchronised) or all at the start of each frame (`"synchronous"`: the worst burst, what
a lock-step fleet would send in real time).

`overhead_ms` is the steady state, from the second frame on; the first frame, in which the
emulator meets every UE for the first time (its channel state, its delivered key's publisher),
is reported apart as `first_frame_overhead_ms`, and the hop is counted from the second frame on
too; the emulator's lateness covers every frame (it is the emulator's own summary).

The emulator asks for real-time scheduling as it does in a fleet (`[channel] realtime_priority`,
see `channel_emulator.scheduling`); this process, which stands in for the fleet and the edge and
stamps what comes back on Zenoh's thread, runs at one priority below it while it drives, so that
the stamps measure the emulator and the transport rather than this process's own wait for a CPU.
What each ran under is reported (`emulator_scheduling`, `driver_scheduling`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from adamap import keys
from adamap.config import ChannelConfig, TransportConfig
from adamap.records import percentiles, read_jsonl
from adamap.schema import DeliveredReport, Tick
from adamap.testing.messages import sample_report
from adamap.testing.ports import loopback_endpoint
from adamap.transport import Bus
from channel_emulator.main import REALTIME_SUMMARY
from channel_emulator.scheduling import normal, real_time


PHASES = ("independent", "synchronous")
"""When each UE sends within a frame period (see the module doc)."""


def measure_overhead(*, ues: int = 150, rate_hz: float = 10.0, seconds: float = 5.0, objects: int = 7,
                     phases: str = "independent", priority: int | None = None) -> dict:
    """Run an emulator process and measure its real-time overhead over `seconds` of traffic;
    `priority` is its `[channel] realtime_priority` (None: the default)."""
    if phases not in PHASES:
        raise ValueError(f"phases {phases!r}: choose one of {', '.join(PHASES)}")
    priority = ChannelConfig().realtime_priority if priority is None else priority
    endpoint = loopback_endpoint()
    with tempfile.TemporaryDirectory() as folder:
        config = Path(folder, "emulator.toml")
        config.write_text(f"[channel]\nrealtime_priority = {int(priority)}\n")
        proc = subprocess.Popen([sys.executable, "-m", "launch", "emulator", "--listen", endpoint, "--clock", "realtime",
                                 "--config", str(config), "--run-dir", folder], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
        try:
            result, sent_ns = _drive(endpoint, ues=ues, rate_hz=rate_hz, seconds=seconds, objects=objects, emulator=proc,
                                     phases=phases, priority=max(0, priority - 1))
        finally:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=30)
        summary = Path(folder, REALTIME_SUMMARY)
        lateness = json.loads(summary.read_text()) if summary.exists() else {}
        result["emulator_late_ms"] = lateness.get("late_ms")
        result["emulator_scheduling"] = lateness.get("scheduling")
        result["emulator_reports_per_admission"] = lateness.get("reports_per_admission")
        result["uplink_hop_ms"] = _uplink_hop_ms(Path(folder, "emulator-messages.jsonl"), sent_ns)
        return result


def _uplink_hop_ms(messages_log: Path, sent_ns: dict) -> dict | None:
    """From this process's put to the emulator's arrival stamp (its log's `sent_s`), p50, p99, max in ms,
    from the second frame on.

    Both are CLOCK_MONOTONIC of one machine. The rest of the overhead is the emulator's lateness
    and the hop back.
    """
    hops = [row["sent_s"] * 1e3 - sent_ns[(row["vehicle_id"], row["frame"])] / 1e6
            for row in read_jsonl(messages_log) if row["frame"] > 0 and (row["vehicle_id"], row["frame"]) in sent_ns]
    return percentiles(hops)


def _with_min(values: list[float]) -> dict | None:
    """`percentiles` of `values` and their min (None when empty)."""
    return {**percentiles(values), "min": min(values)} if values else None


def _stop(bus: Bus, emulator: subprocess.Popen, *, tries: int = 30, wait_s: float = 1.0) -> None:
    """Send the stop tick until the emulator has exited (once, the one stop tick of a bench went
    unseen, and the bench waited 30 s for an emulator that went on serving)."""
    for _ in range(tries):
        bus.put(keys.clock(), Tick(frame=0, stamp_ns=0, run_id="emulator-overhead", stop=True).encode())
        try:
            emulator.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue
    raise RuntimeError(f"the emulator did not stop after {tries} stop ticks")


def _process_cpu_s(pid: int) -> float:
    """User + system CPU seconds so far of process `pid` and its live descendants (the emulator's
    admission process; Linux /proc)."""
    total = 0.0
    for member in _process_tree(pid):
        try:
            with open(f"/proc/{member}/stat", encoding="ascii") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
        except FileNotFoundError:
            continue  # (it exited meanwhile)
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def _process_tree(pid: int) -> list[int]:
    """`pid` and its descendants (from each thread's /proc children list)."""
    tree, todo = [], [pid]
    while todo:
        member = todo.pop()
        tree.append(member)
        for task in Path(f"/proc/{member}/task").glob("*/children"):
            try:
                todo += [int(child) for child in task.read_text().split()]
            except FileNotFoundError:
                continue
    return tree


def _drive(endpoint: str, *, ues: int, rate_hz: float, seconds: float, objects: int, emulator: subprocess.Popen,
           phases: str, priority: int) -> tuple[dict, dict]:
    """Publish the reports at `rate_hz`, receive what is delivered and stop the emulator; (figures, send
    stamps by (vehicle, frame))."""
    emulator_pid = emulator.pid
    rng = np.random.default_rng(0)
    frames = int(seconds * rate_hz)
    payloads = {(vid, frame): sample_report(rng, objects=objects, vehicle_id=vid, frame=frame).encode()
                for frame in range(frames) for vid in range(ues)}
    offset_s = rng.uniform(0.0, 1.0 / rate_hz, ues) if phases == "independent" else np.zeros(ues)
    schedule = sorted((frame / rate_hz + offset_s[vid], vid, frame) for frame in range(frames) for vid in range(ues))
    sent_ns: dict[tuple[int, int], int] = {}
    switch_s = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)  # what comes back is stamped on Zenoh's thread: not up to 5 ms behind the puts
    scheduling = real_time(priority)  # (before the Bus: Zenoh's threads inherit it)
    try:
        with Bus(TransportConfig(mode="client", connect=(endpoint,))) as bus:
            delivered = bus.subscribe(keys.all_delivered_uplink())
            time.sleep(1.0)
            driver_cpu_s, emulator_cpu_s = time.process_time(), _process_cpu_s(emulator_pid)
            start = time.monotonic()
            for at_s, vid, frame in schedule:
                wait_s = start + at_s - time.monotonic()
                if wait_s > 0:
                    time.sleep(wait_s)
                sent_ns[(vid, frame)] = time.monotonic_ns()
                bus.put(keys.vehicle_descriptors(vid), payloads[(vid, frame)])
            driver_cpu_s = time.process_time() - driver_cpu_s  # sending (and receiving, on Zenoh's thread)
            load_average = os.getloadavg()[0]
            end = time.monotonic() + 5.0
            while time.monotonic() < end and len(delivered) < len(sent_ns):
                time.sleep(0.01)  # decode only once everything is in: decoding now would hold up the stamps of the last frame
            emulator_cpu_s = _process_cpu_s(emulator_pid) - emulator_cpu_s
            overheads: dict[int, list[float]] = {}
            for got in delivered.drain():
                message = DeliveredReport.decode(got.payload)
                if not message.lost:
                    sent = sent_ns[(message.vehicle_id, message.frame)]
                    overheads.setdefault(message.frame, []).append((got.received_ns - sent) / 1e6 - message.delay_ms)
            _stop(bus, emulator)
    finally:
        sys.setswitchinterval(switch_s)
        normal()
    steady = [x for frame, values in overheads.items() if frame > 0 for x in values]
    first = overheads.get(0, [])
    return {
        "ues": ues, "rate_hz": rate_hz, "phases": phases, "messages_sent": len(sent_ns), "messages_delivered": len(steady) + len(first),
        "bytes_per_message": int(np.mean([len(p) for p in payloads.values()])),
        "overhead_ms": _with_min(steady),
        "first_frame_overhead_ms": _with_min(first),
        "emulator_cpu_us_per_message": emulator_cpu_s / max(1, len(sent_ns)) * 1e6,
        "driver_cpu_us_per_message": driver_cpu_s / max(1, len(sent_ns)) * 1e6,
        "load_average_1min": load_average,
        "driver_scheduling": scheduling,
    }, sent_ns
