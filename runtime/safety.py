"""The safety supervisor: a snapshot of the step in, a verdict out, no I/O.

Every condition maps, through the ``EVENTS`` table, to a consequence: ``HOLD`` sends a
zero-velocity command this step and keeps the episode going, ``END`` and ``ABORT`` send it and
end the episode (reached, or failed). The loop sends the stop; the supervisor only decides, so
every path is testable without a robot.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from runtime.manifest import STOP_ACTION
from runtime.settings import SafetyConfig


class Consequence(enum.IntEnum):
    CONTINUE = 0
    HOLD = 1
    END = 2
    ABORT = 3


class Event(str, enum.Enum):
    FRAME_STALE = "frame_stale"
    CAMERA_MISSING = "camera_missing"
    FRAME_INVALID = "frame_invalid"
    OVER_BUDGET = "over_budget"
    TOO_MANY_MISSES = "too_many_misses"
    BAD_OUTPUT = "bad_output"
    LOW_CONFIDENCE = "low_confidence"
    GOAL_REACHED = "goal_reached"
    EPISODE_TIMEOUT = "episode_timeout"
    MAX_STEPS = "max_steps"
    LINK_LOST = "link_lost"
    SEND_FAILED = "send_failed"
    SEND_RETRY = "send_retry"
    SIGNAL = "signal"
    TARGET_LOST = "target_lost"
    TARGET_AMBIGUOUS = "target_ambiguous"


EVENTS: dict[Event, Consequence] = {
    Event.FRAME_STALE: Consequence.HOLD,
    Event.CAMERA_MISSING: Consequence.HOLD,
    Event.FRAME_INVALID: Consequence.HOLD,
    Event.OVER_BUDGET: Consequence.HOLD,
    Event.TOO_MANY_MISSES: Consequence.ABORT,
    Event.BAD_OUTPUT: Consequence.HOLD,
    Event.LOW_CONFIDENCE: Consequence.HOLD,
    Event.GOAL_REACHED: Consequence.END,
    Event.EPISODE_TIMEOUT: Consequence.ABORT,
    Event.MAX_STEPS: Consequence.END,
    Event.LINK_LOST: Consequence.ABORT,
    Event.SEND_FAILED: Consequence.ABORT,
    Event.SEND_RETRY: Consequence.HOLD,
    Event.SIGNAL: Consequence.ABORT,
    Event.TARGET_LOST: Consequence.ABORT,
    # Two objects of the target's kind look alike and nothing tells them apart: hold, do not guess.
    Event.TARGET_AMBIGUOUS: Consequence.HOLD,
}


@dataclass(frozen=True)
class Verdict:
    """What the supervisor decided for one step, and why."""

    events: tuple[tuple[Event, str], ...] = ()

    @property
    def consequence(self) -> Consequence:
        return max((EVENTS[e] for e, _ in self.events), default=Consequence.CONTINUE)

    @property
    def allows_motion(self) -> bool:
        return self.consequence == Consequence.CONTINUE

    @property
    def ends_episode(self) -> bool:
        return self.consequence >= Consequence.END

    def reasons(self) -> list[str]:
        return [e.value for e, _ in self.events]

    def __add__(self, other: "Verdict") -> "Verdict":
        return Verdict(self.events + other.events)


@dataclass(frozen=True)
class InputSnapshot:
    """The state of the inputs before inference."""

    # Seconds since the episode started.
    elapsed_s: float
    # Steps completed so far.
    step: int
    # Age (s) of each expected camera's newest frame; None when the camera has no frame.
    frame_ages_s: dict[str, float | None]
    # Cameras whose newest frame could not be decoded, with the reason.
    invalid: dict[str, str] = field(default_factory=dict)
    # The robot link, and why it is down.
    link_ok: bool = True
    link_reason: str = ""


class Supervisor:
    """Counts what spans steps (misses, consecutive stop decisions) and judges each step."""

    def __init__(self, config: SafetyConfig, max_steps: int = 0) -> None:
        self.config = config
        self.max_steps = max_steps
        self.consecutive_misses = 0
        self.consecutive_stops = 0
        self.consecutive_lost = 0

    def review_inputs(self, snap: InputSnapshot) -> Verdict:
        """Checks that need no inference: link, time, step count, camera presence and age."""
        events: list[tuple[Event, str]] = []
        if not snap.link_ok:
            events.append((Event.LINK_LOST, snap.link_reason or "robot link lost"))
        if snap.elapsed_s >= self.config.max_episode_s:
            events.append((Event.EPISODE_TIMEOUT, f"episode ran {snap.elapsed_s:.1f} s (limit {self.config.max_episode_s:g} s)"))
        for view, reason in sorted(snap.invalid.items()):
            events.append((Event.FRAME_INVALID, f"{view}: {reason}"))
        for view, age in sorted(snap.frame_ages_s.items()):
            if view in snap.invalid:
                continue
            if age is None:
                events.append((Event.CAMERA_MISSING, f"{view}: no frame"))
            elif age > self.config.max_frame_age_s:
                events.append((Event.FRAME_STALE, f"{view}: frame {age * 1e3:.0f} ms old (limit {self.config.max_frame_age_s * 1e3:.0f} ms)"))
        return Verdict(tuple(events))

    def review_grounding(self, found: bool) -> Verdict:
        """Grounded encoders: the target not found in any view for ``max_lost_steps`` steps in a row ends it.

        Single misses are the detector's noise, which the policy recovers from the next step (the
        thesis' Section 5.3); a run of them means the target is gone, and driving on is blind.
        """
        self.consecutive_lost = 0 if found else self.consecutive_lost + 1
        if self.consecutive_lost >= self.config.max_lost_steps:
            return Verdict(((Event.TARGET_LOST, f"target not found for {self.consecutive_lost} consecutive steps"),))
        return Verdict()

    def review_progress(self, steps_done: int) -> Verdict:
        """After a step: the episode ends once ``max_steps`` steps are done."""
        if self.max_steps and steps_done >= self.max_steps:
            return Verdict(((Event.MAX_STEPS, f"{steps_done} steps done"),))
        return Verdict()

    def review_output(self, logits: np.ndarray | None, over_budget: bool, elapsed_ms: float = math.nan) -> Verdict:
        """Checks on the model's output and the step's timing; updates the counters."""
        events: list[tuple[Event, str]] = []
        if over_budget:
            self.consecutive_misses += 1
            events.append((Event.OVER_BUDGET, f"step took {elapsed_ms:.0f} ms"))
            if self.consecutive_misses >= self.config.max_consecutive_misses:
                events.append((Event.TOO_MANY_MISSES, f"{self.consecutive_misses} consecutive steps over budget"))
        else:
            self.consecutive_misses = 0
        if logits is None:
            return Verdict(tuple(events))
        logits = np.asarray(logits)
        if logits.shape != (3, 3):
            events.append((Event.BAD_OUTPUT, f"logits shaped {logits.shape}, expected (3, 3)"))
        elif not np.all(np.isfinite(logits)):
            events.append((Event.BAD_OUTPUT, "logits contain NaN or Inf"))
        if any(e == Event.BAD_OUTPUT for e, _ in events) or over_budget:
            self.consecutive_stops = 0
            return Verdict(tuple(events))
        shifted = np.exp(logits - logits.max(axis=-1, keepdims=True))
        confidence = float((shifted / shifted.sum(axis=-1, keepdims=True)).max(axis=-1).min())
        if self.config.min_confidence and confidence < self.config.min_confidence:
            events.append((Event.LOW_CONFIDENCE, f"confidence {confidence:.2f} < {self.config.min_confidence:.2f}"))
        classes = tuple(int(c) for c in logits.argmax(axis=-1))
        if classes == STOP_ACTION:
            self.consecutive_stops += 1
            if self.consecutive_stops >= self.config.stop_after:
                events.append((Event.GOAL_REACHED, f"{self.consecutive_stops} consecutive stop decisions"))
        else:
            self.consecutive_stops = 0
        return Verdict(tuple(events))
