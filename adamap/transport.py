"""Zenoh sessions for adamap processes: the only module that imports zenoh.

A process opens one `Bus` (router, peer or client; multicast scouting off unless asked), puts
bytes on keys, and receives samples through an `Inbox`: the Zenoh callback only appends the
sample's key and bytes to a thread-safe queue, so that no work runs on Zenoh's callback thread
(a slow callback builds an unbounded backlog). An inbox is a FIFO or, where only the latest
matters, a bounded latest-only ring. Liveliness tokens give presence.

A process that must not share the interpreter with a callback thread (the real-time channel
emulator) subscribes with `queued=True` instead: Zenoh keeps the samples in its own queue and the
process takes them off when it chooses (`QueuedInbox`), each stamped with the time the Zenoh
router took it in (its HLC timestamp) rather than with the time Python got round to it.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from adamap.config import TransportConfig

log = logging.getLogger(__name__)


def zenoh_config(config: TransportConfig) -> zenoh.Config:
    """A Zenoh config from adamap's transport settings."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(config.mode))
    if config.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
    if config.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(config.multicast_scouting)))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(config.shared_memory)))
    if config.mode == "client" and config.connect:
        # Keep retrying the router instead of failing at start, so agents may start first.
        conf.insert_json5("connect/timeout_ms", json.dumps(-1))
    _apply_tls(conf, config)
    if config.access_control_file:
        conf.insert_json5("access_control", _read_text(config.access_control_file, "access_control_file"))
    return conf


def _apply_tls(conf: zenoh.Config, config: TransportConfig) -> None:
    """TLS settings of tls/ endpoints: the CA, this process's certificate and key, mTLS."""
    tls = {"root_ca_certificate": config.tls_root_ca_certificate,
           "listen_certificate": config.tls_certificate, "listen_private_key": config.tls_private_key,
           "connect_certificate": config.tls_certificate, "connect_private_key": config.tls_private_key}
    for name, path in tls.items():
        if path:
            _read_text(path, name)  # a missing file is named here, not deep inside Zenoh
            conf.insert_json5(f"transport/link/tls/{name}", json.dumps(str(path)))
    if config.tls_mtls:
        missing = [name for name in ("tls_root_ca_certificate", "tls_certificate", "tls_private_key")
                   if not getattr(config, name)]
        if missing:
            raise ValueError(f"mTLS needs {', '.join(missing)} in [transport]")
        conf.insert_json5("transport/link/tls/enable_mtls", json.dumps(True))


def _read_text(path: str, name: str) -> str:
    try:
        with open(path, encoding="utf-8") as handle:
            return handle.read()
    except OSError as error:
        raise ValueError(f"[transport] {name} = {path!r}: {error.strerror}") from None


@dataclass
class Received:
    """One sample taken off the bus: its key, its bytes, and when it arrived (monotonic ns)."""

    key: str
    payload: bytes
    received_ns: int
    deleted: bool = False


class Inbox:
    """Samples handed off Zenoh's callback thread: FIFO, or the latest `latest_only` of them.

    A latest-only inbox drops the oldest sample when full and counts the drops.
    """

    def __init__(self, *, latest_only: int | None = None):
        self._items: collections.deque[Received] = collections.deque(maxlen=latest_only)
        self._ready = threading.Condition()
        self.dropped = 0

    def put(self, item: Received) -> None:
        with self._ready:
            if self._items.maxlen is not None and len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self._ready.notify()

    def get(self, timeout_s: float | None = None) -> Received | None:
        """The next sample, waiting up to `timeout_s` (None: forever); None on time-out."""
        with self._ready:
            if not self._ready.wait_for(lambda: self._items, timeout=timeout_s):
                return None
            return self._items.popleft()

    def drain(self) -> list[Received]:
        """Every sample waiting now, oldest first, without blocking."""
        with self._ready:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        with self._ready:
            return len(self._items)


QUEUED_CAPACITY = 65_536
"""Samples a `QueuedInbox` holds before Zenoh waits for the process to take some."""
QUEUED_POLL_S = 5e-4
"""How often `QueuedInbox.get` looks at its queue while it waits (Zenoh's queue has no timed wait)."""


def monotonic_ns_of(timestamp, offset_ns: int) -> int:
    """The monotonic-clock ns of a Zenoh timestamp (an NTP64 time since the Unix epoch), given
    `offset_ns` = realtime minus monotonic ns of this process now."""
    return timestamp.get_time_as_ntp64().as_nanos() - offset_ns


class QueuedInbox:
    """Samples kept in Zenoh's own queue until taken: no Python runs when one arrives.

    Each sample's `received_ns` (monotonic) is when the first Zenoh router on its way took it in,
    from the timestamp that router attached (Zenoh routers timestamp every sample by default; in
    the process that is the router, that is the moment the sample came off the socket), or, for a
    sample with none, when it was taken off the queue. It reads like a FIFO `Inbox` (`get`,
    `drain`, `len`); it drops nothing: when Zenoh's queue is full, Zenoh waits.
    """

    def __init__(self, handler, *, clock_ns=time.monotonic_ns, sleep_s=time.sleep, poll_s: float = QUEUED_POLL_S):
        self._handler, self._clock_ns, self._sleep_s, self._poll_s = handler, clock_ns, sleep_s, poll_s
        self._items: collections.deque[Received] = collections.deque()
        self.stamped = self.unstamped = 0
        """Samples that carried a router timestamp, and those that did not."""

    def _pull(self) -> None:
        """Move every sample waiting in Zenoh's queue to `_items`."""
        offset_ns = None
        while (sample := self._handler.try_recv()) is not None:
            if offset_ns is None:  # once per pull: follows a slewing system clock
                offset_ns = time.time_ns() - time.monotonic_ns()
            stamp = sample.timestamp
            if stamp is None:
                self.unstamped += 1
                received_ns = self._clock_ns()
            else:
                self.stamped += 1
                received_ns = monotonic_ns_of(stamp, offset_ns)
            self._items.append(Received(str(sample.key_expr), sample.payload.to_bytes(), received_ns))

    def get(self, timeout_s: float | None = None) -> Received | None:
        """The next sample, looking every `poll_s` for up to `timeout_s` (None: forever); None on time-out."""
        end_ns = None if timeout_s is None else self._clock_ns() + int(timeout_s * 1e9)
        while True:
            self._pull()
            if self._items:
                return self._items.popleft()
            left_s = self._poll_s if end_ns is None else (end_ns - self._clock_ns()) * 1e-9
            if left_s <= 0:
                return None
            self._sleep_s(min(self._poll_s, left_s))

    def drain(self) -> list[Received]:
        """Every sample waiting now, oldest first, without blocking."""
        self._pull()
        items = list(self._items)
        self._items.clear()
        return items

    def __len__(self) -> int:
        self._pull()
        return len(self._items)


class Bus:
    """One Zenoh session of a process, with the publishers, subscribers and tokens it declared.

    Use as a context manager (or call `close`): a process with an open session can hang at exit.
    """

    def __init__(self, config: TransportConfig):
        self.config = config
        self.session = zenoh.open(zenoh_config(config))
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list = []
        self._closed = False

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def put(self, key: str, payload: bytes, *, express: bool = False, block: bool = True) -> None:
        """Publish `payload` on `key` (a declared publisher per key, reused)."""
        publisher = self._publishers.get(key)
        if publisher is None:
            congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            publisher = self.session.declare_publisher(
                key, congestion_control=congestion, express=express
            )
            self._publishers[key] = publisher
        publisher.put(payload)

    def subscribe(self, key: str, *, latest_only: int | None = None, queued: bool = False) -> Inbox | QueuedInbox:
        """Subscribe to `key`; samples arrive in the returned inbox (`queued`: a `QueuedInbox`)."""
        if queued:
            if latest_only is not None:
                raise ValueError("subscribe: a queued inbox keeps every sample (latest_only must be None)")
            handler = zenoh.handlers.FifoChannel(QUEUED_CAPACITY)
            subscriber = self.session.declare_subscriber(key, handler)
            self._declared.append(subscriber)
            return QueuedInbox(subscriber.handler)
        inbox = Inbox(latest_only=latest_only)

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.put(Received(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns()))

        self._declared.append(self.session.declare_subscriber(key, on_sample))
        return inbox

    def declare_token(self, key: str):
        """A liveliness token on `key`, alive until the bus closes or the process dies."""
        token = self.session.liveliness().declare_token(key)
        self._declared.append(token)
        return token

    def watch_presence(self, key: str) -> Inbox:
        """Liveliness changes on `key` (history included): PUT = joined, `deleted` = left."""
        inbox = Inbox()

        def on_change(sample: zenoh.Sample) -> None:
            deleted = sample.kind == zenoh.SampleKind.DELETE
            inbox.put(Received(str(sample.key_expr), b"", time.monotonic_ns(), deleted))

        self._declared.append(
            self.session.liveliness().declare_subscriber(key, on_change, history=True)
        )
        return inbox

    def serve(self, key: str, answer) -> None:
        """A queryable on `key`: `answer()` returns the reply bytes (run on Zenoh's thread, keep it quick)."""

        def on_query(query: zenoh.Query) -> None:
            try:
                query.reply(key, answer())
            except Exception:  # a failing answer must not kill the session's thread
                log.exception("queryable %s failed", key)

        self._declared.append(self.session.declare_queryable(key, on_query))

    def query(self, key: str, *, timeout_s: float = 2.0) -> list[bytes]:
        """Ask the queryables on `key`; the payloads of their replies."""
        replies = self.session.get(key, timeout=timeout_s)
        payloads = []
        for reply in replies:
            if reply.ok is not None:
                payloads.append(reply.ok.payload.to_bytes())
        return payloads

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for entity in [*self._publishers.values(), *self._declared]:
            try:
                entity.undeclare()
            except Exception:  # closing must go on whatever one entity says
                log.debug("undeclare failed", exc_info=True)
        self.session.close()


def transport_config(*, mode: str = "client", connect=(), listen=(), base: TransportConfig | None = None) -> TransportConfig:
    """Transport settings from CLI flags over a base config (TLS and access control kept)."""
    base = base or TransportConfig()
    return dataclasses.replace(
        base, mode=mode or base.mode, connect=tuple(connect) or base.connect, listen=tuple(listen) or base.listen
    )
