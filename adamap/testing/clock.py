"""A fake clock for unit tests: time moves only when the test says so."""

from __future__ import annotations


class FakeClock:
    """Monotonic seconds that advance by `advance` or `sleep`, never by themselves."""

    def __init__(self, start_s: float = 0.0):
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError("a clock does not go back")
        self.now_s += seconds

    sleep = advance

    @property
    def now_ns(self) -> int:
        return int(round(self.now_s * 1e9))
