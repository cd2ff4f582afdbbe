"""Real-time holding of delayed messages: a heap keyed by delivery time, order kept per UE.

The emulator pushes each message with the `Delivery` the model gave it and pops what is due on
its clock. A UE's messages never overtake each other: a message is held at least until the
same UE's previous message is out (its channel already delivers in order; this guards against
rounding and against callers that mix delays). Pure: the clock is the caller's `now_s`.
"""

from __future__ import annotations

import heapq
from typing import Any


class DelayLine:
    """Messages held until their delivery time; `pop_due(now_s)` releases them in order."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Any]] = []  # (release time, push number, payload)
        self._seq = 0
        self._last_at_s: dict[int, float] = {}

    def push(self, *, ue_id: int, deliver_at_s: float, payload: Any) -> float:
        """Hold `payload`; returns the time it will be released (not before the UE's previous)."""
        at_s = max(deliver_at_s, self._last_at_s.get(ue_id, float("-inf")))
        self._last_at_s[ue_id] = at_s
        heapq.heappush(self._heap, (at_s, self._seq, payload))
        self._seq += 1
        return at_s

    def pop_due(self, now_s: float) -> list[Any]:
        """The payloads due at `now_s`, by delivery time, ties in push order."""
        due = []
        while self._heap and self._heap[0][0] <= now_s:
            due.append(heapq.heappop(self._heap)[2])
        return due

    def pop_due_timed(self, now_s: float) -> list[tuple[float, Any]]:
        """`pop_due`, each payload with the time it was due (its release time, see `push`)."""
        due = []
        while self._heap and self._heap[0][0] <= now_s:
            at_s, _, payload = heapq.heappop(self._heap)
            due.append((at_s, payload))
        return due

    def next_due_s(self) -> float | None:
        """When the next message is due (for the emulator's sleep); None when empty."""
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)
