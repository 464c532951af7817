"""The control loop: sample -> infer -> supervise -> publish, at a fixed rate.

While step k infers, Zenoh (or the Spot driver's thread) keeps replacing each camera's
latest-frame buffer, so step k+1 reads the newest frames without a queue of stale ones. Every
step is timed by stage; a step whose result arrives after its budget is discarded and a stop is
sent instead. Whatever ends the loop (goal reached, a fault, a signal, an exception), the last
thing it does is send a zero-velocity command.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drivers.base import (
    Command,
    DriverError,
    RetryableDriverError,
    RobotDriver,
    guard_command,
)
from runtime.actions import command_for
from runtime.policy import Decision, Policy
from runtime.rate import RateKeeper
from runtime.safety import (
    EVENTS,
    Consequence,
    Event,
    InputSnapshot,
    Supervisor,
    Verdict,
)
from runtime.settings import RuntimeConfig

log = logging.getLogger(__name__)

STAGES = ("acquire", "preprocess", "infer", "command", "total")


@dataclass
class StepRecord:
    """What happened in one step: timings (ms), frame age (ms), decision, command, events."""

    index: int
    stamp_s: float
    timings_ms: dict[str, float]
    frame_age_ms: float | None
    classes: tuple[int, int, int] | None
    logits: list | None
    command: Command | None
    reasons: list[str]
    details: list[str]
    over_budget: bool


@dataclass
class EpisodeResult:
    """How the episode ended, and its steps: the newest ``loop.keep_steps`` of them (memory stays
    bounded however long a run is), ``step_count`` in all."""

    outcome: str = "running"
    reason: str = ""
    steps: deque[StepRecord] = field(default_factory=deque)
    step_count: int = 0
    safety_stops: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0
    deadline_misses: int = 0

    @property
    def reached(self) -> bool:
        return self.outcome == "reached"


def stamp_problem(age_s: float, max_ahead_s: float) -> str:
    """Why a frame's age (receiver's clock minus its stamp) cannot be trusted, or "".

    A stamp of nan or inf gives an age that every "older than" check passes; a stamp from the
    future (a wrong clock, a bad time sync) gives a negative age that looks fresher than fresh.
    """
    if not math.isfinite(age_s):
        return "frame stamp is not a finite time"
    if age_s < -max_ahead_s:
        return f"frame stamped {-age_s * 1e3:.0f} ms ahead of this computer's clock (limit {max_ahead_s * 1e3:.0f} ms): check the clocks' sync"
    return ""


class ControlLoop:
    """One episode of the policy driving a robot; build it, call ``set_goal``, then ``run``."""

    def __init__(self, policy: Policy, driver: RobotDriver, config: RuntimeConfig,
                 on_step: Callable[[StepRecord], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time,
                 recorder=None, sleep: Callable[[float], None] = time.sleep) -> None:
        self.policy = policy
        self.driver = driver
        self.config = config
        self.supervisor = Supervisor(config.safety, config.loop.max_steps)
        self.on_step = on_step
        # An ``EpisodeRecorder``: each step's frames, decision, command, latencies, events.
        self.recorder = recorder
        # Injectable time, so that a test can run the loop on a fake clock (tests/runtime/test_loop.py).
        self.clock = clock
        self.wall = wall
        self.sleep = sleep
        self.stop_requested: str | None = None
        self.failed_sends = 0
        self._last_reasons: tuple[str, ...] = ()

    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop the robot and end (from a signal handler or another thread)."""
        self.stop_requested = reason

    # -- one step ------------------------------------------------------------------------
    def sample(self, rate: RateKeeper, elapsed_s: float, step: int):
        with rate.section("acquire"):
            frames = self.driver.latest_frames()
            link_ok, link_reason = self.driver.link_ok()
        now = self.wall()
        invalid = {v: r for v, r in frames.invalid.items() if v in self.policy.views}
        ages = {view: (now - frames.frames[view].stamp_s) if view in frames.frames else None
                for view in self.policy.views}
        for view, age in ages.items():
            if view in invalid or age is None:
                continue
            reason = stamp_problem(age, self.config.safety.max_frame_ahead_s)
            if reason:
                invalid[view] = reason
        snapshot = InputSnapshot(elapsed_s=elapsed_s, step=step, frame_ages_s=ages, invalid=invalid,
                                 link_ok=link_ok, link_reason=link_reason)
        verdict = self.supervisor.review_inputs(snapshot)
        if self.stop_requested:
            verdict = verdict + Verdict(((Event.SIGNAL, self.stop_requested),))
        known = [a for v, a in ages.items() if a is not None and v not in invalid]
        frame_age = max(known) if known else None
        return frames, verdict, frame_age

    def infer(self, rate: RateKeeper, frames) -> tuple[np.ndarray | None, str]:
        try:
            with rate.section("preprocess"):
                views = self.policy.prepare({v: f.image for v, f in frames.frames.items()})
            with rate.section("infer"):
                logits = np.asarray(self.policy.infer(views))
        except (ValueError, KeyError) as exc:
            return None, f"preprocessing failed: {exc}"
        except Exception as exc:  # noqa: BLE001 - onnxruntime errors must stop, not crash
            return None, f"inference failed: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        return (logits[0] if logits.ndim == 3 and logits.shape[0] == 1 else logits), ""

    def supervise(self, logits: np.ndarray | None, error: str, elapsed_ms: float) -> Verdict:
        over_budget = elapsed_ms > self.config.loop.budget_s * 1e3
        verdict = self.supervisor.review_output(logits, over_budget, elapsed_ms)
        if error:
            verdict = verdict + Verdict(((Event.BAD_OUTPUT, error),))
        found = getattr(self.policy, "found", None)  # grounded policies say whether they saw the target
        ambiguous = getattr(self.policy, "hold_reason", "")  # ... and when they could not tell which it is
        if ambiguous and logits is not None and not error:
            verdict = verdict + Verdict(((Event.TARGET_AMBIGUOUS, ambiguous),))
        elif found is not None and logits is not None and not error:
            verdict = verdict + self.supervisor.review_grounding(found)
            if self.config.grounding.goal_check and found and self.policy.at_goal():
                verdict = verdict + Verdict(((Event.GOAL_REACHED, "goal check: box and mask centre match the goal view"),))
        return verdict

    def publish(self, rate: RateKeeper, verdict: Verdict, decision: Decision | None) -> tuple[Command | None, Verdict]:
        with rate.section("command"):
            if verdict.allows_motion and decision is not None:
                try:
                    command = guard_command(command_for(decision.classes, self.config.action))
                    self.driver.send(command)
                    self.failed_sends = 0
                    return command, verdict
                except RetryableDriverError as exc:
                    # a transient link error the driver already retried: hold the robot this step;
                    # max_consecutive_misses of them in a row end the episode
                    self.failed_sends += 1
                    event = Event.SEND_RETRY if self.failed_sends < self.config.safety.max_consecutive_misses else Event.SEND_FAILED
                    verdict = verdict + Verdict(((event, f"{exc} ({self.failed_sends} in a row)"),))
                except DriverError as exc:
                    verdict = verdict + Verdict(((Event.SEND_FAILED, str(exc)),))
            self.driver.stop()
            return Command.zero(self.config.action.ttl_s), verdict

    # -- the episode ----------------------------------------------------------------------
    def run(self) -> EpisodeResult:
        if not self.policy.has_goal:
            raise RuntimeError("set the goal before running the loop")
        result = EpisodeResult(steps=deque(maxlen=self.config.loop.keep_steps))
        rate = RateKeeper(self.config.loop.rate_hz, clock=self.clock, sleep=self.sleep)
        start = self.clock()
        step = 0
        self.failed_sends = 0
        try:
            self.driver.loop_started()
            while True:
                rate.start_step()
                step_start = self.clock()
                frames, verdict, frame_age = self.sample(rate, step_start - start, step)
                logits, decision = None, None
                elapsed_ms = (self.clock() - step_start) * 1e3
                if verdict.allows_motion:
                    logits, error = self.infer(rate, frames)
                    elapsed_ms = (self.clock() - step_start) * 1e3
                    verdict = verdict + self.supervise(logits, error, elapsed_ms)
                    if logits is not None and logits.shape == (3, 3) and np.all(np.isfinite(logits)):
                        decision = Decision.from_logits(logits)
                over_budget = any(e == Event.OVER_BUDGET for e, _ in verdict.events)
                command, verdict = self.publish(rate, verdict, decision)
                rate.sections["total"] = self.clock() - step_start
                record = self._record(step, rate, frame_age, decision, command, verdict, over_budget)
                result.steps.append(record)
                result.step_count += 1
                result.deadline_misses += int(over_budget)
                for reason in record.reasons:
                    result.safety_stops[reason] = result.safety_stops.get(reason, 0) + 1
                self._log_verdict(verdict)
                if self.recorder is not None:
                    self.recorder.step(record, frames, record.stamp_s)
                    grounding = getattr(self.policy, "last", None)  # grounded policies: boxes and masks
                    if grounding is not None:
                        self.recorder.grounding(grounding, record.stamp_s)
                if self.on_step:
                    self.on_step(record)
                step += 1
                verdict = verdict + self.supervisor.review_progress(step)
                if verdict.ends_episode:
                    self._finish(result, verdict)
                    break
                rate.keep_time()
        except BaseException as exc:
            result.outcome, result.reason = "aborted", f"{type(exc).__name__}: {exc}"
            raise
        finally:
            self.driver.stop()  # every exit ends in a zero-velocity command
            result.duration_s = self.clock() - start
        return result

    def _finish(self, result: EpisodeResult, verdict: Verdict) -> None:
        consequence = verdict.consequence
        event, detail = next((e, d) for e, d in verdict.events if EVENTS[e] == consequence)
        if consequence == Consequence.END:
            result.outcome = "reached" if event == Event.GOAL_REACHED else event.value
        else:
            result.outcome = "aborted"
        result.reason = f"{event.value}: {detail}"

    def _record(self, index, rate, frame_age, decision, command, verdict, over_budget) -> StepRecord:
        timings = {stage: rate.sections[stage] * 1e3 for stage in STAGES if stage in rate.sections}
        # Safety stops: what held or aborted the robot (reaching the goal or max_steps is not one).
        stops = [e.value for e, _ in verdict.events if EVENTS[e] in (Consequence.HOLD, Consequence.ABORT)]
        return StepRecord(
            index=index, stamp_s=self.wall(), timings_ms=timings,
            frame_age_ms=None if frame_age is None else frame_age * 1e3,
            classes=decision.classes if decision else None,
            logits=decision.logits.tolist() if decision else None,
            command=command, reasons=stops,
            details=[f"{e.value}: {d}" for e, d in verdict.events], over_budget=over_budget,
        )

    def _log_verdict(self, verdict: Verdict) -> None:
        reasons = tuple(verdict.reasons())
        if reasons != self._last_reasons and verdict.events:
            for event, detail in verdict.events:
                if event != Event.MAX_STEPS:
                    log.warning("stop: %s (%s)", event.value, detail)
        elif not reasons and self._last_reasons:
            log.info("moving again")
        self._last_reasons = reasons
