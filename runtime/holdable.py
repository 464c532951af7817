"""The start-up check: what control rate this bundle can hold on this machine, before the robot moves.

A grounded bundle on a CPU can take seconds per step. Started at 5 Hz it would miss every
deadline and abort after a few held steps; worse, a user would not learn why. So ``lm-run``
times a few real steps on the robot's first frames (after the sessions' warm-up, paced at the
loop's rate as the loop will step them: on a shared CPU a step after an idle rest of a period is
slower than one straight after another, 8-14% for int8 on a 2-core VM) and refuses to
start when the median step takes more than ``loop.startup_headroom`` (80%) of the latency budget
(a step over the budget stops the robot, so the slower steps need the rest), naming the rate it
can hold and the way to run it there: a lower ``--rate`` or, below the velocity commands'
lifetime, ``action.mode=displacement`` (one relative move per decision, as the thesis authors ran
it). ``lm-run --mock`` lowers a rate it was not given instead, and says so (``adapted_rate``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from configs.errors import UserError
from runtime.settings import ActionConfig, LoopConfig


@dataclass(frozen=True)
class RateCheck:
    """Median and slowest of the timed steps (ms), and the rate (Hz) the median step allows."""

    steps: int
    median_ms: float
    max_ms: float
    rate_hz: float
    budget_ms: float
    # The share of the budget the median step may take (loop.startup_headroom).
    headroom: float = 1.0

    @property
    def holdable_hz(self) -> float:
        return 1e3 / self.median_ms if self.median_ms > 0 else math.inf

    @property
    def fits(self) -> bool:
        return self.median_ms <= self.headroom * self.budget_ms

    @property
    def safe_rate_hz(self) -> float:
        """The highest rate, in hundredths of a Hz, at which the median step keeps the headroom."""
        if math.isinf(self.holdable_hz):  # a step too quick for the clock
            return math.inf
        return math.floor(self.holdable_hz * self.headroom * 100) / 100

    def to_dict(self) -> dict:
        return {"steps": self.steps, "median_ms": self.median_ms, "max_ms": self.max_ms,
                "holdable_hz": self.holdable_hz, "rate_hz": self.rate_hz, "budget_ms": self.budget_ms,
                "headroom": self.headroom}


def time_steps(policy, images: Mapping[str, np.ndarray], runs: int, period_s: float = 0.0,
               clock: Callable[[], float] = time.perf_counter,
               sleep: Callable[[float], None] = time.sleep) -> list[float]:
    """Milliseconds of ``runs`` full policy steps (prepare + infer) on ``images``, one every
    ``period_s`` (0: back to back); the episode restarts after."""
    times = []
    try:
        for k in range(runs):
            start = clock()
            policy.infer(policy.prepare(images))
            end = clock()
            times.append((end - start) * 1e3)
            if k + 1 < runs and end - start < period_s:
                sleep(period_s - (end - start))
    finally:
        policy.restart()
    return times


def check_rate(times_ms: list[float], loop: LoopConfig) -> RateCheck:
    return RateCheck(len(times_ms), float(np.median(times_ms)), float(max(times_ms)), loop.rate_hz, loop.budget_s * 1e3,
                     loop.startup_headroom)


def adapted_rate(check: RateCheck, action: ActionConfig, headroom: float) -> float | None:
    """For a mock: the rate (hundredths of a Hz) at which the median step takes ``headroom`` of
    the budget, where the checked rate leaves it less; None where it does not, or where velocity
    commands would expire between steps at that rate."""
    if not 0 < headroom <= 1 or check.median_ms <= headroom * check.budget_ms:
        return None
    rate = math.floor(check.holdable_hz * headroom * 100) / 100 if check.median_ms > 0 else math.inf
    if rate <= 0 or (action.mode == "velocity" and rate < 1.0 / action.ttl_s):
        return None
    return rate


def suggestion(check: RateCheck, action: ActionConfig) -> str:
    """How to run a bundle that does not hold the configured rate."""
    rate = check.safe_rate_hz
    if rate <= 0:
        return "run it on a GPU (inference.providers)"
    if action.mode == "velocity" and rate < 1.0 / action.ttl_s:
        rate = min(rate, 1.0 / action.step_time_s)
        return (f"pass --rate {rate:g} --set action.mode=displacement (one move per decision: velocity commands "
                f"live {action.ttl_s:g} s), or run it on a GPU")
    return f"pass --rate {rate:g}, or run it on a GPU"


def require_holdable(check: RateCheck, action: ActionConfig, providers: str) -> None:
    """Refuse to start a loop whose typical step cannot meet its budget."""
    if not check.fits:
        raise UserError(
            f"this bundle's step takes {check.median_ms:.0f} ms here (median of {check.steps}, {providers}), over "
            f"{check.headroom:.0%} of the {check.budget_ms:g} ms budget at {check.rate_hz:g} Hz (loop.startup_headroom: "
            f"slower steps need the rest); it can hold {check.safe_rate_hz:.2f} Hz with that headroom: "
            f"{suggestion(check, action)}")
