"""An in-memory stand-in for `adamap.transport.Bus`, for unit tests of process logic.

It matches keys with Zenoh's `*` (one segment) and `**` (any segments) wildcards, delivers
synchronously into the same `Inbox` type, and tracks liveliness tokens.
"""

from __future__ import annotations

import time

from adamap.transport import Inbox, Received


def key_matches(pattern: str, key: str) -> bool:
    """Whether concrete `key` matches key expression `pattern` (`*` and `**` wildcards)."""
    return _match(pattern.split("/"), key.split("/"))


def _match(pattern: list[str], key: list[str]) -> bool:
    if not pattern:
        return not key
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    if head == "*" or head == key[0]:
        return _match(rest, key[1:])
    return False


class _Token:
    def __init__(self, bus: MemoryBus, key: str):
        self.bus, self.key = bus, key

    def undeclare(self) -> None:
        self.bus._drop_token(self.key)


class MemoryBus:
    """Several in-process `Bus`-like endpoints share one MemoryBus; each call is a process's view."""

    def __init__(self):
        self._subscribers: list[tuple[str, Inbox]] = []
        self._watchers: list[tuple[str, Inbox]] = []
        self._tokens: dict[str, int] = {}
        self._queryables: dict[str, object] = {}
        self.published: list[tuple[str, bytes]] = []

    def __enter__(self) -> MemoryBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def put(self, key: str, payload: bytes, **_options) -> None:
        self.published.append((key, payload))
        now = time.monotonic_ns()
        for pattern, inbox in self._subscribers:
            if key_matches(pattern, key):
                inbox.put(Received(key, bytes(payload), now))

    def subscribe(self, key: str, *, latest_only: int | None = None, queued: bool = False) -> Inbox:
        """An inbox of `key`'s samples, stamped at `put` (so `queued`, whose stamps are the router's, changes nothing here)."""
        inbox = Inbox(latest_only=latest_only)
        self._subscribers.append((key, inbox))
        return inbox

    def declare_token(self, key: str) -> _Token:
        self._tokens[key] = self._tokens.get(key, 0) + 1
        self._notify(key, deleted=False)
        return _Token(self, key)

    def _drop_token(self, key: str) -> None:
        self._tokens[key] -= 1
        if self._tokens[key] == 0:
            del self._tokens[key]
            self._notify(key, deleted=True)

    def _notify(self, key: str, *, deleted: bool) -> None:
        for pattern, inbox in self._watchers:
            if key_matches(pattern, key):
                inbox.put(Received(key, b"", time.monotonic_ns(), deleted))

    def watch_presence(self, key: str) -> Inbox:
        inbox = Inbox()
        self._watchers.append((key, inbox))
        for token in self._tokens:
            if key_matches(key, token):
                inbox.put(Received(token, b"", time.monotonic_ns(), False))
        return inbox

    def serve(self, key: str, answer) -> None:
        self._queryables[key] = answer

    def query(self, key: str, *, timeout_s: float = 2.0) -> list[bytes]:
        return [answer() for pattern, answer in self._queryables.items() if key_matches(key, pattern) or key_matches(pattern, key)]

    def close(self) -> None:
        self._subscribers.clear()
        self._watchers.clear()
