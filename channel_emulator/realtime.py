"""The real-time loop of the channel emulator: reports held until their delivery times."""

from __future__ import annotations

import collections
import gc
import heapq
import itertools
import math
import time

from adamap.channel.delayline import DelayLine
from adamap.records import percentiles
from channel_emulator.emulator import Emulator, Routed

IDLE_BATCH = 16
"""Held reports encoded (or logged) per round of the real-time loop while it is idle."""
GC_YOUNG_OBJECTS = 20_000
"""A real-time emulator collects its young garbage when this many objects accumulated (and it is idle)."""
GC_FULL_INTERVAL_S = 30.0
"""... and everything it allocated since it started serving, at most this often (it is idle then too)."""
GC_LEAD_S = 5e-3
"""Garbage is collected only when no report is due within this."""
ADMIT_BATCH = 8
"""Reports an early admission waits for (a channel-model call costs about 0.5 ms whatever its
size, and 55 us more a report: admitting UEs that send at independent phases one or two at a
time took 560 us of CPU a report)..."""
ADMIT_AGE_S = 4e-3
"""... unless the oldest pending report has waited this long."""


class RealTime:
    """The real-time loop: one thread holds the reports in a heap and puts each out when due.

    A report enters the radio when its sample arrived (the inbox's monotonic stamp: with the
    transport's queued inbox, when the Zenoh router took it in, in Rust, however busy this loop
    is), so the time spent decoding and modelling it is inside its emulated delay, not added to
    it. Arrivals have their headers checked at once and wait in `pending`. They are admitted in
    one batch (one channel-model call, which fixes their delivery times) when admitting them is
    due, `guard_s` plus their estimated admission time before the earliest of them could be
    delivered (`ChannelModel.min_delay_ms`); or earlier, once the inbox has been quiet for
    `quiet_s` (a burst is over) with at least ADMIT_BATCH pending, or, with fewer, once the
    oldest has waited ADMIT_AGE_S and no held report falls due (within `lead_s`) during the
    admission's estimated time. (While samples are pending the loop sleeps in steps of
    `quiet_s`.) Reports due are put out first; encoding a held report (earliest due first) waits
    until nothing is pending or due within `lead_s`, and a report due before that is encoded as
    it goes out; its log line is written after it went out, when the loop is idle.
    Between events the loop sleeps on the inbox.
    """

    def __init__(self, bus, emulator: Emulator, *, lead_s: float = 0.5e-3, quiet_s: float = 0.5e-3, guard_s: float = 2e-3,
                 clock_s=time.monotonic, sleep_s=time.sleep):
        self.bus, self.emulator, self.clock_s, self.sleep_s = bus, emulator, clock_s, sleep_s
        self.lead_s, self.quiet_s, self.guard_s = lead_s, quiet_s, guard_s
        self.line = DelayLine()
        self.pending: list = []
        """Samples arrived and not admitted yet, oldest first, with their checked headers (`Emulator.check`)."""
        self.unfinished: list[tuple[float, int, Routed]] = []
        """A heap of the held reports not encoded yet, earliest delivery first (an entry whose report
        was encoded as it went out is dropped when it comes up)."""
        self._unfinished_seq = itertools.count()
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

    def serve(self, raw, ticks, *, poll_s: float, stopped) -> None:
        """Serve until `stopped(ticks, refusals)`; reports still pending or held then are logged, not delivered."""
        while not stopped(ticks, self.emulator.refusals):
            self.put_due()
            self.hold(raw.drain())
            if not self.pending or self.clock_s() < self.admit_by_s():
                if self.idle_work(raw):
                    continue
                now_s, due_s = self.clock_s(), self.line.next_due_s()
                wake_s = min(now_s + poll_s, math.inf if due_s is None else due_s, self.admit_by_s() if self.pending else math.inf)
                if self.pending:  # a burst is arriving: sleep through it rather than wake (and take the GIL) per sample
                    self.sleep_s(max(0.0, min(wake_s - now_s, self.quiet_s)))
                    continue
                item = raw.get(timeout_s=max(0.0, wake_s - now_s))
                if item is not None:
                    self.hold([item])
                continue
            self.admit()
        self.admit()
        for routed in [*(entry[2] for entry in self.unfinished), *self.line.pop_due(math.inf)]:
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
            while self.unfinished and self.unfinished[0][2].wire is not None:
                heapq.heappop(self.unfinished)  # encoded as it went out
            if self.unfinished:
                self.emulator.finish(heapq.heappop(self.unfinished)[2])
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
        """Check the headers of arrived samples (while the rest of their burst arrives) and keep
        them for the next admission."""
        for item in items:
            self.pending.append((item, self.emulator.check(item.key, item.payload)))
            bound_s = self.emulator.model.min_delay_ms(len(item.payload)) * 1e-3
            self._earliest_due_s = min(self._earliest_due_s, item.received_ns * 1e-9 + bound_s)

    def admit_by_s(self) -> float:
        """When the pending samples may be admitted: the inbox quiet with ADMIT_BATCH of them; with
        fewer, the oldest ADMIT_AGE_S old and no held report due during the admission; at the
        latest, in time for the earliest of them to be delivered (see the class doc)."""
        admission_s = len(self.pending) * self._admit_s_per_report
        in_time_s = self._earliest_due_s - self.guard_s - admission_s
        quiet_s = self.pending[-1][0].received_ns * 1e-9 + self.quiet_s
        if len(self.pending) < ADMIT_BATCH:
            quiet_s = max(quiet_s, self.pending[0][0].received_ns * 1e-9 + ADMIT_AGE_S)
        else:
            return min(quiet_s, in_time_s)  # a whole batch (a burst): at once, before it is due
        due_s = self.line.next_due_s()
        if due_s is not None and due_s - self.lead_s < max(quiet_s, self.clock_s()) + admission_s:
            return in_time_s  # a report falls due during an early admission: wait for the deadline or the next round
        return min(quiet_s, in_time_s)

    def admit(self) -> None:
        """Route the pending samples (one batch) and hold each report until its delivery time."""
        if not self.pending:
            return
        items, self.pending, self._earliest_due_s = self.pending, [], math.inf
        start_s = self.clock_s()
        batch = [(item.key, item.payload, item.received_ns * 1e-9) for item, _ in items]
        for routed in self.emulator.admit_batch(batch, fields=[fields for _, fields in items]):
            if routed is not None:
                routed.deliver_at_s = self.line.push(ue_id=routed.vehicle_id, deliver_at_s=routed.deliver_at_s, payload=routed)
                heapq.heappush(self.unfinished, (routed.deliver_at_s, next(self._unfinished_seq), routed))
        self.admissions, self.admitted = self.admissions + 1, self.admitted + len(items)
        per_report_s = (self.clock_s() - start_s) / len(items)
        self._admit_s_per_report = 0.8 * self._admit_s_per_report + 0.2 * per_report_s

    def lateness(self) -> dict:
        """How late the reports went out against their delivery times (count; p50, p99, max in ms, None before any),
        and the admissions: batches and reports per batch."""
        late_ms = [x * 1e3 for x in self.late_s]
        return {"reports": len(late_ms), "late_ms": percentiles(late_ms),
                "admissions": self.admissions, "reports_per_admission": self.admitted / max(1, self.admissions)}

    def put_due(self) -> None:
        """Put out every held report whose delivery time has come."""
        for routed in self.line.pop_due(self.clock_s()):
            self.bus.put(routed.key, self.emulator.finish(routed))
            self.late_s.append(self.clock_s() - routed.deliver_at_s)
            self.unlogged.append(routed)
