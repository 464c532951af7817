"""``ControlLoop`` on a fake driver and a fake clock: every verdict, and every way out ends in a stop.

No process, no network, no sleeping: the clock moves only when the loop sleeps or a scripted step
says it took time, so deadlines, frame ages and time limits are exact.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from drivers.base import VIEWS, Command, CommandMode, DriverError, Frame, FrameSet, PersistentDriverError, RobotDriver
from runtime.loop import ControlLoop
from runtime.settings import RuntimeConfig

FORWARD = np.array([[0, 0, 9.0], [0, 9.0, 0], [0, 9.0, 0]], np.float32)  # classes (2, 1, 1): drive forward
STOP = np.array([[0, 9.0, 0]] * 3, np.float32)  # classes (1, 1, 1)
WALL_OFFSET = 1_700_000_000.0  # the wall clock is the fake clock plus this


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)

    def wall(self) -> float:
        return self.now + WALL_OFFSET


class FakeDriver(RobotDriver):
    """Fresh frames of every view at each read unless a script says otherwise; records what it is sent."""

    cameras = VIEWS

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.events: list[tuple[str, Command | None]] = []
        self.frame_age_s = 0.05
        self.missing: set[str] = set()
        self.invalid: dict[str, str] = {}
        self.link = (True, "")
        self.send_error: DriverError | None = None
        self.read_error: Exception | None = None

    def connect(self) -> None:
        pass

    def latest_frames(self) -> FrameSet:
        if self.read_error is not None:
            raise self.read_error
        stamp = self.clock.wall() - self.frame_age_s
        frames = {v: Frame(np.zeros((8, 8, 3), np.uint8), stamp) for v in VIEWS if v not in self.missing | set(self.invalid)}
        return FrameSet(frames, dict(self.invalid))

    def send(self, command: Command) -> None:
        if self.send_error is not None:
            raise self.send_error
        self.events.append(("send", command))

    def stop(self) -> None:
        self.events.append(("stop", None))

    def link_ok(self) -> tuple[bool, str]:
        return self.link

    def close(self) -> None:
        pass

    @property
    def sent(self) -> list[Command]:
        return [c for kind, c in self.events if kind == "send"]


class ScriptedPolicy:
    """Decides what a script says; ``step_s`` is how long each inference takes on the fake clock."""

    views = VIEWS
    streams = VIEWS
    has_goal = True

    def __init__(self, clock: FakeClock, logits: Callable[[int], np.ndarray] = lambda k: FORWARD) -> None:
        self.clock = clock
        self.logits = logits
        self.step_s = 0.01
        self.calls = 0

    def prepare(self, images):
        return images

    def infer(self, views):
        self.clock.now += self.step_s
        self.calls += 1
        return np.asarray(self.logits(self.calls - 1))[None]


class GroundedScript(ScriptedPolicy):
    """A grounded policy that sees its target only while ``seen(step)`` says so."""

    def __init__(self, clock: FakeClock, seen: Callable[[int], bool]) -> None:
        super().__init__(clock)
        self.seen = seen

    @property
    def found(self) -> bool:
        return self.seen(self.calls - 1)


def config(**sections) -> RuntimeConfig:
    base = RuntimeConfig()
    return dataclasses.replace(base, **{name: dataclasses.replace(getattr(base, name), **values)
                                        for name, values in sections.items()})


def run(policy_factory=ScriptedPolicy, prepare_driver=lambda d: None, on_step=None, **sections):
    clock = FakeClock()
    driver = FakeDriver(clock)
    prepare_driver(driver)
    policy = policy_factory(clock)
    loop = ControlLoop(policy, driver, config(**sections), clock=clock, wall=clock.wall, sleep=clock.sleep,
                       on_step=on_step and (lambda record: on_step(record, driver, clock, loop)))
    result = loop.run()
    return result, driver, policy, clock


def assert_ends_in_a_stop(driver: FakeDriver) -> None:
    assert driver.events[-1] == ("stop", None)


def test_a_clean_step_sends_the_decided_velocity_with_its_ttl():
    result, driver, _, clock = run(loop={"max_steps": 3})
    assert result.outcome == "max_steps" and len(result.steps) == 3
    assert [(c.mode, c.x, c.y, c.yaw, c.ttl_s) for c in driver.sent] == [(CommandMode.VELOCITY, 0.2, 0.0, 0.0, 0.6)] * 3
    assert clock.now == pytest.approx(0.4 + 0.01)  # three steps at 5 Hz: the loop slept out each period
    assert result.deadline_misses == 0 and result.safety_stops == {}
    assert_ends_in_a_stop(driver)


@pytest.mark.parametrize("fault, reason", [
    (lambda d: setattr(d, "frame_age_s", 0.8), "frame_stale"),
    (lambda d: d.missing.add("left"), "camera_missing"),
    (lambda d: d.invalid.update(back="truncated"), "frame_invalid"),
    (lambda d: setattr(d, "frame_age_s", float("nan")), "frame_invalid"),
    (lambda d: setattr(d, "frame_age_s", float("-inf")), "frame_invalid"),
    (lambda d: setattr(d, "frame_age_s", -0.5), "frame_invalid"),  # stamped half a second in the future
])
def test_a_bad_input_holds_the_robot_without_inferring_and_the_episode_goes_on(fault, reason):
    def on_step(record, driver, clock, loop):
        if record.index == 0:
            fault(driver)
        elif record.index == 1:
            driver.frame_age_s, driver.missing, driver.invalid = 0.05, set(), {}

    result, driver, policy, _ = run(on_step=on_step, loop={"max_steps": 4})
    assert [set(s.reasons) for s in result.steps] == [set(), {reason}, set(), set()]
    assert result.steps[1].command.is_zero and result.steps[1].classes is None
    assert policy.calls == 3  # the held step did not infer
    assert [kind for kind, _ in driver.events] == ["send", "stop", "send", "send", "stop"]
    assert result.outcome == "max_steps" and set(result.safety_stops) == {reason}


@pytest.mark.parametrize("logits, detail", [
    (np.full((3, 3), np.nan, np.float32), "NaN or Inf"),
    (np.zeros((2, 3), np.float32), "logits shaped"),
])
def test_a_bad_model_output_holds_the_robot(logits, detail):
    result, driver, _, _ = run(lambda c: ScriptedPolicy(c, lambda k: logits if k == 1 else FORWARD), loop={"max_steps": 3})
    assert result.steps[1].reasons == ["bad_output"] and detail in " ".join(result.steps[1].details)
    assert [kind for kind, _ in driver.events] == ["send", "stop", "send", "stop"]


def test_an_exception_inside_inference_holds_the_robot_and_names_it():
    def logits(k):
        if k == 0:
            raise RuntimeError("onnxruntime: bad alloc\nsecond line")
        return FORWARD

    result, driver, _, _ = run(lambda c: ScriptedPolicy(c, logits), loop={"max_steps": 2})
    assert result.steps[0].reasons == ["bad_output"]
    assert "inference failed: RuntimeError: onnxruntime: bad alloc" in result.steps[0].details[0]
    assert driver.events[0] == ("stop", None) and len(driver.sent) == 1


def test_low_confidence_holds_the_robot_when_enabled():
    unsure = np.array([[0.1, 0.0, 0.2], [0, 9.0, 0], [0, 9.0, 0]], np.float32)
    result, driver, _, _ = run(lambda c: ScriptedPolicy(c, lambda k: unsure), loop={"max_steps": 2},
                               safety={"min_confidence": 0.5})
    assert [s.reasons for s in result.steps] == [["low_confidence"]] * 2 and driver.sent == []


def test_a_late_step_is_discarded_and_three_in_a_row_abort():
    def slow(clock):
        policy = ScriptedPolicy(clock)
        policy.step_s = 0.25  # over the 200 ms budget at 5 Hz
        return policy

    result, driver, _, _ = run(slow)
    assert result.outcome == "aborted" and result.reason.startswith("too_many_misses")
    assert [s.over_budget for s in result.steps] == [True, True, True] and result.deadline_misses == 3
    assert driver.sent == [] and [kind for kind, _ in driver.events] == ["stop"] * 4


def test_a_miss_is_forgiven_by_a_step_in_time():
    def sometimes_slow(clock):
        policy = ScriptedPolicy(clock)
        original = policy.infer

        def infer(views):
            policy.step_s = 0.25 if policy.calls in (0, 1, 3, 4) else 0.01
            return original(views)

        policy.infer = infer
        return policy

    result, _, _, _ = run(sometimes_slow, loop={"max_steps": 6})
    assert result.outcome == "max_steps" and result.deadline_misses == 4


def test_two_stop_decisions_end_the_episode_as_reached():
    result, driver, _, _ = run(lambda c: ScriptedPolicy(c, lambda k: STOP if k >= 2 else FORWARD))
    assert result.outcome == "reached" and result.reached and len(result.steps) == 4
    assert result.reason.startswith("goal_reached") and result.safety_stops == {}
    assert len(driver.sent) == 3  # the first stop decision is a zero-velocity command sent like any other
    assert driver.sent[-1].is_zero
    assert_ends_in_a_stop(driver)


def test_the_episode_time_limit_aborts():
    result, driver, _, clock = run(safety={"max_episode_s": 1.0})
    assert result.outcome == "aborted" and result.reason.startswith("episode_timeout")
    assert clock.now == pytest.approx(1.0, abs=0.02) and result.safety_stops == {"episode_timeout": 1}
    assert_ends_in_a_stop(driver)


def test_a_lost_link_aborts_at_once():
    def on_step(record, driver, clock, loop):
        if record.index == 1:
            driver.link = (False, "robot liveliness token disappeared")

    result, driver, _, _ = run(on_step=on_step)
    assert result.outcome == "aborted" and "liveliness token disappeared" in result.reason
    assert len(result.steps) == 3 and result.steps[-1].reasons == ["link_lost"]
    assert_ends_in_a_stop(driver)


def test_a_failed_send_aborts_with_a_stop():
    result, driver, _, _ = run(prepare_driver=lambda d: setattr(d, "send_error", PersistentDriverError("lease lost")))
    assert result.outcome == "aborted" and result.reason == "send_failed: lease lost"
    assert len(result.steps) == 1 and result.steps[0].command.is_zero
    assert driver.events == [("stop", None), ("stop", None)]


def test_an_exception_outside_inference_propagates_after_a_stop():
    def on_step(record, driver, clock, loop):
        driver.read_error = OSError("camera thread died")

    clock = FakeClock()
    driver = FakeDriver(clock)
    loop = ControlLoop(ScriptedPolicy(clock), driver, config(), clock=clock, wall=clock.wall, sleep=clock.sleep,
                       on_step=lambda record: on_step(record, driver, clock, loop))
    with pytest.raises(OSError, match="camera thread died"):
        loop.run()
    assert_ends_in_a_stop(driver)
    assert len(driver.sent) == 1


def test_a_signal_stops_the_robot_and_ends_the_episode_as_aborted():
    def on_step(record, driver, clock, loop):
        if record.index == 1:
            loop.request_stop("SIGTERM")

    result, driver, _, _ = run(on_step=on_step)
    assert result.outcome == "aborted" and result.reason == "signal: SIGTERM" and len(result.steps) == 3
    assert result.steps[-1].command.is_zero and result.steps[-1].reasons == ["signal"]
    assert_ends_in_a_stop(driver)


def test_a_target_lost_for_max_lost_steps_aborts_a_grounded_policy():
    result, driver, _, _ = run(lambda c: GroundedScript(c, lambda k: k < 2), safety={"max_lost_steps": 3})
    assert result.outcome == "aborted" and result.reason.startswith("target_lost")
    assert len(result.steps) == 5 and len(driver.sent) == 4  # single misses still move: the detector's noise
    assert_ends_in_a_stop(driver)


class AmbiguousScript(GroundedScript):
    """A grounded policy that cannot tell its target from a look-alike while ``unsure(step)`` says so."""

    def __init__(self, clock: FakeClock, unsure: Callable[[int], bool]) -> None:
        super().__init__(clock, lambda k: not unsure(k))
        self.unsure = unsure

    @property
    def hold_reason(self) -> str:
        return "2 objects 80 deg apart look like the target" if self.unsure(self.calls - 1) else ""


def test_an_ambiguous_target_holds_the_robot_without_counting_it_lost_and_moves_again_once_told_apart():
    result, driver, _, _ = run(lambda c: AmbiguousScript(c, lambda k: k < 6), safety={"max_lost_steps": 3},
                               loop={"max_steps": 8})
    assert result.outcome == "max_steps"  # six unsure steps, more than max_lost_steps, did not abort it
    assert result.safety_stops == {"target_ambiguous": 6}
    assert [r.command is not None and r.command.x > 0 for r in result.steps] == [False] * 6 + [True] * 2
    assert "look like the target" in result.steps[0].details[0]
    assert_ends_in_a_stop(driver)


def test_a_loop_without_a_goal_refuses_to_start_and_sends_nothing():
    clock = FakeClock()
    driver = FakeDriver(clock)
    policy = ScriptedPolicy(clock)
    policy.has_goal = False
    with pytest.raises(RuntimeError, match="set the goal"):
        ControlLoop(policy, driver, config(), clock=clock, wall=clock.wall, sleep=clock.sleep).run()
    assert driver.events == []


def test_every_step_is_recorded_with_its_stage_timings():
    result, _, _, _ = run(loop={"max_steps": 2})
    for step in result.steps:
        assert set(step.timings_ms) == {"acquire", "preprocess", "infer", "command", "total"}
        assert step.timings_ms["infer"] == pytest.approx(10.0) and step.frame_age_ms == pytest.approx(50.0)


def test_a_non_finite_command_is_never_sent_and_aborts_with_a_stop(monkeypatch):
    import runtime.loop

    monkeypatch.setattr(runtime.loop, "command_for", lambda classes, action: Command(CommandMode.VELOCITY, float("nan"), 0.0, 0.0, 0.6))
    result, driver, _, _ = run(loop={"max_steps": 3})
    assert driver.sent == []
    assert result.outcome == "aborted" and "not finite" in result.reason
    assert_ends_in_a_stop(driver)


def test_a_retryable_send_error_holds_the_robot_and_three_in_a_row_abort():
    from drivers.base import RetryableDriverError

    def on_step(record, driver, clock, loop):
        driver.send_error = RetryableDriverError("robot_command failed, retryable: TimedOutError") if record.index in (0, 2, 3, 4) else None

    result, driver, _, _ = run(on_step=on_step, loop={"max_steps": 10})
    assert [s.reasons for s in result.steps] == [[], ["send_retry"], [], ["send_retry"], ["send_retry"], ["send_failed"]]
    assert result.outcome == "aborted" and "3 in a row" in result.reason
    assert_ends_in_a_stop(driver)


def test_the_driver_is_told_when_the_loop_starts_asking_for_frames():
    class Watching(FakeDriver):
        def loop_started(self):
            self.events.append(("loop_started", None))

    clock = FakeClock()
    driver = Watching(clock)
    ControlLoop(ScriptedPolicy(clock), driver, config(loop={"max_steps": 1}), clock=clock, wall=clock.wall, sleep=clock.sleep).run()
    assert driver.events[0] == ("loop_started", None)


def test_a_long_run_keeps_only_the_newest_steps_in_memory_and_counts_them_all():
    result, _, _, _ = run(loop={"max_steps": 12, "keep_steps": 5})
    assert result.step_count == 12 and len(result.steps) == 5
    assert [s.index for s in result.steps] == [7, 8, 9, 10, 11]
