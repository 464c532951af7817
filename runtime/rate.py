"""Fixed-rate loop timing: absolute deadlines, lag detection, per-section timing.

``keep_time()`` sleeps to ``next += period``, so one late step does not shift every later one;
``section(name)`` times the parts of a step. The clock is injectable so tests are exact.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager


class RateKeeper:
    """Keeps a loop at ``rate_hz``; ``lagging`` when the smoothed period exceeds period / 0.9."""

    def __init__(self, rate_hz: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.period_s = 1.0 / rate_hz
        self._clock = clock
        self._sleep = sleep
        self._next = clock() + self.period_s
        self._last = clock()
        self.frame = 0
        self.avg_dt_s = self.period_s
        self.sections: dict[str, float] = {}

    @property
    def remaining_s(self) -> float:
        """Time left until the current step's deadline (negative when late)."""
        return self._next - self._clock()

    @property
    def lagging(self) -> bool:
        return self.avg_dt_s > self.period_s / 0.9

    def monitor_time(self) -> bool:
        """Account for one step without sleeping; True when the step ran past its deadline."""
        now = self._clock()
        dt = now - self._last
        self._last = now
        self.avg_dt_s = 0.9 * self.avg_dt_s + 0.1 * dt
        late = now > self._next
        self._next += self.period_s
        if now > self._next:  # more than a whole period behind: skip the missed ticks
            missed = int((now - self._next) / self.period_s) + 1
            self._next += missed * self.period_s
        self.frame += 1
        return late

    def keep_time(self) -> bool:
        """Sleep until the next deadline; True when this step was already late."""
        remaining = self.remaining_s
        if remaining > 0:
            self._sleep(remaining)
        return self.monitor_time()

    def start_step(self) -> None:
        self.sections = {}

    @contextmanager
    def section(self, name: str) -> Iterator[None]:
        """Time a part of the step into ``sections[name]`` (seconds)."""
        start = self._clock()
        try:
            yield
        finally:
            self.sections[name] = self.sections.get(name, 0.0) + self._clock() - start
