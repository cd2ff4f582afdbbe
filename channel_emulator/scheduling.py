"""Real-time CPU scheduling for a real-time emulator process (Linux SCHED_RR), where it is allowed.

A real-time emulator holds each report until its delivery time, so every millisecond it waits
for a CPU is a millisecond the report goes out late. On the shared 2-core machine here, with
the vehicles and the edge (or the bench's stand-in for them) busy beside it, that wait was most
of its lateness: in `adamap bench channel` (150 UEs at 10 Hz, runs alternating) it put reports
out late by p99 1.0 to 1.2 ms at normal priority and 0.25 to 0.27 ms under SCHED_RR when the UEs
send at independent phases, and by p99 11 to 12 against 2.8 to 3.2 ms when they all send at the
frame start. So a real-time emulator asks for
round-robin real-time scheduling (`[channel] realtime_priority`) before it starts its admission
process and opens Zenoh: both inherit it, the admission process and Zenoh's threads.

The process sleeps whenever nothing is due, so it takes the CPU only for the work it must do on
time, and Linux's real-time throttling (`/proc/sys/kernel/sched_rt_runtime_us`, 95 % by
default) keeps the rest of the machine running even if it did not. Where the policy is not
permitted (no CAP_SYS_NICE and no RLIMIT_RTPRIO, e.g. in an unprivileged container), the
process runs as before and says so.
"""

from __future__ import annotations

import os

MAX_PRIORITY = 99
"""The highest SCHED_RR priority Linux has (1 is the lowest)."""


def real_time(priority: int) -> str:
    """Schedule the calling thread, and the threads and processes it starts from now on, round
    robin at `priority` (1-99; 0 leaves the scheduling alone). Returns what it runs under, e.g.
    "SCHED_RR 10", "normal" or "normal (SCHED_RR 10 not permitted: ...)"."""
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"real-time priority must be 0 (off) to {MAX_PRIORITY}, got {priority}")
    if priority == 0:
        return "normal"
    if not hasattr(os, "sched_setscheduler"):
        return f"normal (SCHED_RR {priority}: not available on this system)"
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
    except OSError as error:
        return f"normal (SCHED_RR {priority} not permitted: {error.strerror or error})"
    return f"SCHED_RR {priority}"


def normal() -> None:
    """Schedule the calling thread normally again (SCHED_OTHER), e.g. after a measurement."""
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
