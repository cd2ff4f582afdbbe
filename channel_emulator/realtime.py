"""The real-time loop of the channel emulator: reports held until their delivery times."""

from __future__ import annotations

import collections
import gc
import itertools
import math
import time

from adamap.channel.delayline import DelayLine
from adamap.records import percentiles
from channel_emulator.admission import AdmissionProcess
from channel_emulator.emulator import Emulator

GC_YOUNG_OBJECTS = 20_000
"""A real-time emulator collects its young garbage when this many objects accumulated (and it is idle)."""
GC_FULL_INTERVAL_S = 30.0
"""... and everything it allocated since it started serving, at most this often (it is idle then too)."""
GC_LEAD_S = 5e-3
"""Garbage is collected only when no report is due within this."""
ADMIT_BATCH = 8
"""Reports an early admission waits for (a channel-model call costs about 0.5 ms of the admission
process's CPU whatever its size, and 55 us more a report: admitting UEs that send at independent
phases one or two at a time took 560 us of CPU a report)..."""
ADMIT_AGE_S = 4e-3
"""... unless the oldest pending report has waited this long."""
ADMIT_MAX = 32
"""Pending reports admitted at once, whatever else: a burst goes to the admission process while it
arrives (what the loop took in since it last looked, at least this many), not once it is over,
and the admission process routes the first part while the rest comes in."""


class RealTime:
    """The real-time loop: one thread holds the reports in a heap and puts each out when due,
    while an admission process (see `admission`) routes, encodes and logs them.

    A report enters the radio when its sample arrived (the inbox's monotonic stamp: with the
    transport's queued inbox, when the Zenoh router took it in, in Rust, however busy this loop
    is), so the time spent checking and admitting it is inside its emulated delay, not added to
    it. Arrivals have their headers checked at once (refusals are counted here) and wait in
    `pending`. They go to the admission process in one batch (one channel-model call, which
    fixes their delivery times) when admitting them is due, `guard_s` plus their estimated
    admission time before the earliest of them could be delivered (`ChannelModel.min_delay_ms`);
    or earlier: at once with ADMIT_MAX pending, once the inbox has been quiet for `quiet_s` (a
    burst is over) with at least ADMIT_BATCH pending, or, with fewer, once the oldest has waited
    ADMIT_AGE_S. Admitted reports come back encoded, earliest due first, and are held until due;
    reports due are put out first. While samples are pending or a batch is being admitted the
    loop sleeps in steps of `quiet_s`; otherwise on the inbox, until the next report is due.

    The admission process admits the batches in the order sent, so the delays are what admitting
    them in this loop would give (the lock-step emulator does that). With it, the loop's own
    lateness at 150 UEs, 10 Hz and independent phases went from p99 1.7-2.8 ms to 0.6-1.2 ms in most
    runs here (`adamap bench channel`, back to back), for about 30 % more CPU a report (the two
    ends' pickling).
    """

    def __init__(self, bus, emulator: Emulator, *, admissions: AdmissionProcess | None = None, quiet_s: float = 0.5e-3,
                 guard_s: float = 2e-3, clock_s=time.monotonic, sleep_s=time.sleep):
        self.bus, self.emulator, self.clock_s, self.sleep_s = bus, emulator, clock_s, sleep_s
        self.quiet_s, self.guard_s = quiet_s, guard_s
        self.admissions_process = admissions
        """Where batches are admitted (None: `serve` starts one for the emulator's channel configuration,
        writing the emulator's message log, and stops it)."""
        self.line = DelayLine()
        self.pending: list = []
        """Samples arrived and not admitted yet, oldest first, with their checked headers (`Emulator.check`)."""
        self.admitting: dict[int, tuple[float | None, int]] = {}
        """Batches in the admission process by sequence number: (when sent, None once its first chunk is
        back; its reports)."""
        self._seq = itertools.count()
        self.late_s: collections.deque[float] = collections.deque(maxlen=100_000)
        """How late the latest reports went out against their delivery times (this process's clock)."""
        self.admissions = 0
        """Batches admitted so far."""
        self.admitted = 0
        """Samples admitted so far (refused ones included)."""
        self._earliest_due_s = math.inf
        self._full_gc_s = clock_s()
        self._admit_s_per_report = 1e-4
        """Running estimate of the admission time of one report in a batch (there, and its first chunk back)."""

    def serve(self, raw, ticks, *, poll_s: float, stopped, updates=None) -> None:
        """Serve until `stopped(ticks, refusals)`; reports still pending or held then are logged, not
        delivered. With `updates` (the edge's map updates, `[channel] downlink`), each goes to the
        admission process as it arrives, to be broadcast in every cell."""
        own = self.admissions_process is None
        if own:
            paths = [None if log is None else log.path for log in (self.emulator.messages, self.emulator.downlink_messages)]
            self.admissions_process = AdmissionProcess(self.emulator.model.config, messages_path=paths[0], downlink_path=paths[1])
        try:
            self._serve(raw, ticks, updates, poll_s=poll_s, stopped=stopped)
            self.admit()
            while self.admitting:
                self.take_admitted(wait=True)
        finally:
            if own:
                self.admissions_process.close()

    def _serve(self, raw, ticks, updates, *, poll_s: float, stopped) -> None:
        while not stopped(ticks, self.emulator.refusals):
            self.take_admitted()
            self.put_due()
            self.hold(raw.drain())
            if updates is not None and len(updates):
                self.broadcast(updates.drain())
            if self.pending and self.clock_s() >= self.admit_by_s():
                self.admit()
                continue
            if self.idle_work(raw):
                continue
            now_s, due_s = self.clock_s(), self.line.next_due_s()
            wake_s = min(now_s + poll_s, math.inf if due_s is None else due_s, self.admit_by_s() if self.pending else math.inf)
            if self.pending or self.admitting:  # a burst arriving, or a batch to take back: look again soon
                self.sleep_s(max(0.0, min(wake_s - now_s, self.quiet_s)))
                continue
            item = raw.get(timeout_s=max(0.0, wake_s - now_s))
            if item is not None:
                self.hold([item])

    def idle_work(self, raw) -> bool:
        """Collect garbage while nothing is pending, arriving, being admitted or due within GC_LEAD_S;
        False when there was nothing to do now."""
        if self.pending or self.admitting or len(raw):
            return False
        now_s, due_s = self.clock_s(), self.line.next_due_s()
        return (due_s is None or due_s - now_s > GC_LEAD_S) and self._collect_garbage(now_s)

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
        """Check the headers of arrived samples (while the rest of their burst arrives) and keep
        them for the next admission."""
        for item in items:
            self.pending.append((item, self.emulator.check(item.key, item.payload)))
            bound_s = self.emulator.model.min_delay_ms(len(item.payload)) * 1e-3
            self._earliest_due_s = min(self._earliest_due_s, item.received_ns * 1e-9 + bound_s)

    def admit_by_s(self) -> float:
        """When the pending samples may be admitted: at once with ADMIT_MAX of them; the inbox quiet
        with ADMIT_BATCH of them; with fewer, the oldest ADMIT_AGE_S old; at the latest, in time for
        the earliest of them to be delivered (see the class doc)."""
        if len(self.pending) >= ADMIT_MAX:
            return -math.inf
        in_time_s = self._earliest_due_s - self.guard_s - len(self.pending) * self._admit_s_per_report
        quiet_s = self.pending[-1][0].received_ns * 1e-9 + self.quiet_s
        if len(self.pending) < ADMIT_BATCH:
            quiet_s = max(quiet_s, self.pending[0][0].received_ns * 1e-9 + ADMIT_AGE_S)
        return min(quiet_s, in_time_s)

    def admit(self) -> None:
        """Send the pending samples (one batch) to the admission process."""
        if not self.pending:
            return
        items, self.pending, self._earliest_due_s = self.pending, [], math.inf
        seq = next(self._seq)
        self.admitting[seq] = (self.clock_s(), len(items))
        self.admissions_process.submit(seq, [(item.key, item.payload, item.received_ns * 1e-9) for item, _ in items],
                                       [fields for _, fields in items])
        self.admissions, self.admitted = self.admissions + 1, self.admitted + len(items)

    def broadcast(self, updates: list) -> None:
        """Send map updates to the admission process at once (it routes what it was sent before first)."""
        seq = next(self._seq)
        self.admitting[seq] = (None, 0)  # (not an admission: it estimates nothing)
        self.admissions_process.submit(seq, [], [], [(item.key, item.payload, item.received_ns * 1e-9) for item in updates])
        self.emulator.broadcasts += len(updates)

    def take_admitted(self, *, wait: bool = False) -> None:
        """Hold the reports the admission process sent back until their delivery times (`wait`: wait
        for some if none is in yet)."""
        for seq, reports, last, refused in self.admissions_process.results(wait=wait):
            for key, reason, size_bytes in refused:
                self.emulator.refusals.refuse(key, reason, size_bytes=size_bytes)
            for report in reports:
                if report.vehicle_id >= 0:  # (a broadcast's is -1 - its cell)
                    self.emulator.lost += report.lost
                    self.emulator.delivered += not report.lost
                self.line.push(ue_id=report.vehicle_id, deliver_at_s=report.deliver_at_s, payload=report)
            through = [s for s in self.admitting if s <= seq]
            first = [self.admitting[s] for s in through if self.admitting[s][0] is not None]
            if first:  # the first chunk of a call: how long its earliest due report took to come back
                per_report_s = (self.clock_s() - first[0][0]) / sum(count for _, count in first)
                self._admit_s_per_report = 0.8 * self._admit_s_per_report + 0.2 * per_report_s
            for s in through:
                if last:
                    del self.admitting[s]
                else:
                    self.admitting[s] = (None, self.admitting[s][1])

    def lateness(self) -> dict:
        """How late the reports went out against their delivery times (count; p50, p99, max in ms, None before any),
        and the admissions: batches and reports per batch."""
        late_ms = [x * 1e3 for x in self.late_s]
        return {"reports": len(late_ms), "late_ms": percentiles(late_ms),
                "admissions": self.admissions, "reports_per_admission": self.admitted / max(1, self.admissions)}

    def put_due(self) -> None:
        """Put out every held report whose delivery time has come."""
        for at_s, report in self.line.pop_due_timed(self.clock_s()):
            self.bus.put(report.key, report.wire)
            self.late_s.append(self.clock_s() - at_s)
