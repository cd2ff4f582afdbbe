"""The admissions of a real-time emulator, in a process of their own beside its loop.

A real-time emulator puts each report out at its delivery time. Admitting reports (the
channel-model call that fixes their delivery times, each report's DeliveredReport encoding, its
log line) took about 1.4 ms a batch of 9 here, and at 150 UEs and 10 Hz reports fall due every
0.7 ms: admitted in the loop, a batch was being admitted when 97 % of the reports that went out
more than 1 ms late fell due; admitted in a thread, the loop waited for the interpreter behind
it. So the admissions run in a child process (`python -m channel_emulator.admission`): the loop
checks each report's header (it counts and logs the refusals), sends each batch there with its
arrival times, and takes the admitted reports back as they come, while it goes on putting out
what is due.

The child admits the batches in the order sent, with an `Emulator` of the same channel
configuration; batches that waited while it was busy go through in one channel-model call,
which routes them as admitting each in turn would, so the delays are what the loop would have
given. It sends a call's reports back earliest due first, encoded, in chunks of CHUNK_REPORTS,
and writes their log lines when no batch waits. With `[channel] downlink` the loop also sends it
the edge's map updates, which it broadcasts (`Emulator.broadcast`) to the cells' vehicles it
learnt from the reports; their broadcasts come back in the chunks like reports.

The two ends speak over a socket pair with `multiprocessing.connection` (pickled objects, a
length prefix each); the child exits when told to stop or when its end closes.
"""

from __future__ import annotations

import collections
import gc
import socket
import subprocess
import sys
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import NamedTuple

from adamap.config import ChannelConfig
from adamap.refusals import Refusals
from channel_emulator.emulator import Cast, Emulator, Routed, make_emulator as _emulator

READY = "ready"
"""What the child sends once its model is built."""
START_TIMEOUT_S = 60.0
"""How long the parent waits for the child (importing numpy and scipy takes 1-2 s here)."""


class Admitted(NamedTuple):
    """One report as the admission process made it, ready to go out."""

    deliver_at_s: float
    """When it reaches the edge (the clock of its arrival stamp)."""
    key: str
    """The delivered key it goes out on."""
    vehicle_id: int
    """The sending vehicle (a map update's broadcast: -1 - its cell)."""
    wire: bytes
    """The encoded DeliveredReport (DeliveredMapUpdate)."""
    lost: bool
    """Whether the channel lost it (it still goes out, marked lost)."""


class Chunk(NamedTuple):
    """Admitted reports of one channel-model call, as they come back."""

    seq: int
    """The number of the last batch admitted with it (`AdmissionProcess.submit`): batches waiting
    together are admitted in one call."""
    reports: list[Admitted]
    """Admitted reports, due no earlier than those of the chunks before of the same call."""
    last: bool
    """Whether every batch through `seq` is complete with this chunk."""
    refused: list[tuple[str, str, int]] = []
    """The map updates refused, (key, reason, bytes), on the last chunk (the loop counts and logs them)."""


class AdmissionError(RuntimeError):
    """The admission process failed or went away; the message carries its traceback."""


class AdmissionProcess:
    """The parent's end: `submit` batches in order, `results` takes the admitted ones back.

    Use as a context manager (or call `close`), so the child is stopped and waited for.
    """

    def __init__(self, config: ChannelConfig, *, messages_path: str | Path | None = None,
                 downlink_path: str | Path | None = None, start_timeout_s: float = START_TIMEOUT_S):
        mine, theirs = socket.socketpair()
        try:
            self._process = subprocess.Popen([sys.executable, "-m", "channel_emulator.admission", str(theirs.fileno())],
                                             pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL)
        finally:
            theirs.close()
        self._connection = Connection(mine.detach())
        self._closed = False
        self._submitted: collections.deque[int] = collections.deque()
        """Sequence numbers of the batches submitted and not complete yet, in order."""
        try:
            self._connection.send((config, *(None if path is None else str(path) for path in (messages_path, downlink_path))))
            if not self._connection.poll(start_timeout_s):
                raise AdmissionError(f"the admission process did not start within {start_timeout_s:.0f} s")
            self._expect(self._receive(), READY)
        except BaseException:
            self.close()
            raise

    def submit(self, seq: int, items: list[tuple[str, bytes, float]], fields: list,
               updates: list[tuple[str, bytes, float]] = ()) -> None:
        """Admit one batch of reports (key, payload, sent_s) with their `Emulator.check` fields (None:
        refused, left out), then broadcast the map `updates` (key, payload, sent_s; `[channel]
        downlink`); `seq` numbers the batches in submission order."""
        self._connection.send((seq, items, fields, list(updates)))
        self._submitted.append(seq)

    @property
    def in_flight(self) -> int:
        """Batches submitted and not complete yet."""
        return len(self._submitted)

    def results(self, *, wait: bool = False) -> list[Chunk]:
        """What was admitted since the last call, in submission order: a batch in chunks, earliest due
        first; `wait`: block until something is in (if a batch is in flight)."""
        done = []
        while self.in_flight and self._connection.poll(None if wait and not done else 0):
            chunk = Chunk(*self._expect(self._receive(), None))
            done.append(chunk)
            while chunk.last and self._submitted and self._submitted[0] <= chunk.seq:
                self._submitted.popleft()
        return done

    def close(self) -> None:
        """Stop the child and wait for it (what was not taken back by `results` is dropped); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._connection.send(None)
        except OSError:
            pass  # (it is gone already)
        self._connection.close()
        try:
            self._process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()

    def __enter__(self) -> AdmissionProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _receive(self):
        try:
            return self._connection.recv()
        except (EOFError, OSError) as error:
            raise AdmissionError(f"the admission process went away (exit status {self._process.poll()})") from error

    @staticmethod
    def _expect(got, want):
        if isinstance(got, tuple) and len(got) == 2 and got[0] == "error":
            raise AdmissionError(f"the admission process failed:\n{got[1]}")
        if want is not None and got != want:
            raise AdmissionError(f"the admission process sent {got!r}, expected {want!r}")
        return got


LOG_SLICE = 16
"""Log lines the admission process writes before it looks for a batch again."""
CHUNK_REPORTS = 16
"""Admitted reports sent back a message: a batch comes back earliest due first, in chunks of
this many, so that a burst's first reports are back (and out) while the rest are being encoded."""


def admit(emulator: Emulator, batches: list[tuple[int, list, list, list]], send) -> list:
    """Admit batches (seq, items, fields, updates) that waited together: their reports in one
    channel-model call (in order, which routes each as admitting the batches in turn would), then
    their map updates' broadcasts; encode what goes out earliest due first and `send` it in chunks
    of CHUNK_REPORTS, each named by the last batch's seq (nothing makes one empty chunk; the
    refusals go with the last). Returns the routed reports, whose log lines are still to be written."""
    seq = batches[-1][0]
    items = [item for _, batch, _, _ in batches for item in batch]
    fields = [f for _, _, batch, _ in batches for f in batch]
    routed = [r for r in emulator.admit_batch(items, fields=fields) if r is not None] if items else []
    casts = [cast for _, _, _, updates in batches for key, payload, sent_s in updates
             for cast in emulator.broadcast(key, payload, sent_s=sent_s)]
    out = sorted([*routed, *casts], key=lambda entry: entry.deliver_at_s)
    for start in range(0, max(1, len(out)), CHUNK_REPORTS):
        last = start + CHUNK_REPORTS >= len(out)
        chunk = [_admitted(emulator, entry) for entry in out[start:start + CHUNK_REPORTS]]  # (encoded a chunk at a time)
        send(Chunk(seq, chunk, last, emulator.refusals.take() if last else []))
    return routed


def _admitted(emulator: Emulator, entry: Routed | Cast) -> Admitted:
    """A routed report (encoded now) or a cell's broadcast as it goes back to the loop."""
    if isinstance(entry, Cast):
        return Admitted(entry.deliver_at_s, entry.key, -1 - entry.cell_id, entry.wire, entry.lost)
    return Admitted(entry.deliver_at_s, entry.key, entry.vehicle_id, emulator.finish(entry), entry.delivery.lost)


class Recorded(Refusals):
    """The admission process's refusals, kept to be sent to the loop (which counts and logs them)."""

    def __init__(self):
        super().__init__("emulator")
        self._recorded: list[tuple[str, str, int]] = []

    def refuse(self, key: str, reason: str, *, size_bytes: int = 0) -> None:
        self._recorded.append((key, reason, size_bytes))

    def take(self) -> list[tuple[str, str, int]]:
        """The refusals since the last call."""
        taken, self._recorded = self._recorded, []
        return taken


def serve(connection: Connection) -> None:
    """The child: build the emulator from the first message, then admit what is sent until told to
    stop: every batch waiting at once in one call, and the log lines of admitted reports while
    nothing waits (LOG_SLICE at a time)."""
    logs = []
    try:
        config, messages_path, downlink_path = connection.recv()
        emulator = _emulator(config, Recorded(), messages_path, downlink_path)  # (the loop checks the reports' headers)
        logs = [emulator.messages, emulator.downlink_messages]
        gc.collect()
        gc.freeze()  # (a full collection then scans only what the batches allocate)
        connection.send(READY)
        unlogged: collections.deque = collections.deque()
        stopping = False
        while not stopping:
            if unlogged and not connection.poll(0):
                for _ in range(min(LOG_SLICE, len(unlogged))):
                    emulator.log(unlogged.popleft())
                continue
            requests = [connection.recv()]
            while requests[-1] is not None and connection.poll(0):
                requests.append(connection.recv())
            stopping = requests[-1] is None
            if batches := [request for request in requests if request is not None]:
                unlogged.extend(admit(emulator, batches, connection.send))
        for report in unlogged:
            emulator.log(report)
    except (EOFError, BrokenPipeError, ConnectionResetError):
        return  # the parent closed its end (what it had not taken back is dropped)
    except Exception:
        try:
            connection.send(("error", traceback.format_exc()))
        except OSError:
            pass  # (the parent is gone too)
    finally:
        for log_file in logs:
            if log_file is not None:
                log_file.close()


if __name__ == "__main__":  # (run through the module by name, so that what it sends unpickles as this module's)
    from channel_emulator import admission

    admission.serve(Connection(int(sys.argv[1])))
