"""The start-up check: a bundle too slow for the configured rate is refused before the robot moves."""

import numpy as np
import pytest

from configs.errors import UserError
from drivers.mock import MockConfig
from runtime.holdable import adapted_rate, check_rate, require_holdable, time_steps
from runtime.settings import ActionConfig, LoopConfig


class SlowPolicy:
    """Each step advances a fake clock by ``step_ms``; ``restart`` is counted."""

    def __init__(self, clock, step_ms):
        self.clock, self.step_ms, self.restarts, self.steps = clock, step_ms, 0, 0

    def prepare(self, images):
        return images

    def infer(self, views):
        self.clock.now += self.step_ms / 1e3
        self.steps += 1
        return np.zeros((1, 3, 3), np.float32)

    def restart(self):
        self.restarts += 1


class Clock:
    now = 0.0

    def __call__(self):
        return self.now


def timed(step_ms, runs=3):
    clock = Clock()
    policy = SlowPolicy(clock, step_ms)
    times = time_steps(policy, {"front": None}, runs, clock=clock)
    return policy, times


def test_the_check_times_real_steps_then_restarts_the_episode():
    policy, times = timed(40.0, runs=4)
    assert policy.steps == 4 and policy.restarts == 1 and times == pytest.approx([40.0] * 4)
    check = check_rate(times, LoopConfig(rate_hz=5.0))
    assert check.fits and check.holdable_hz == pytest.approx(25.0) and check.budget_ms == pytest.approx(200.0)
    require_holdable(check, ActionConfig(), "CPUExecutionProvider")  # fits: no error


def test_the_check_paces_its_steps_at_the_loops_rate_as_the_loop_will():
    clock, rests = Clock(), []

    def sleep(seconds):
        rests.append(round(seconds, 9))
        clock.now += seconds

    policy = SlowPolicy(clock, 40.0)
    times = time_steps(policy, {"front": None}, 3, period_s=0.2, clock=clock, sleep=sleep)
    assert times == pytest.approx([40.0] * 3) and rests == [0.16, 0.16]  # the rest of each period, none after the last
    slow = SlowPolicy(clock, 400.0)
    time_steps(slow, {"front": None}, 3, period_s=0.2, clock=clock, sleep=sleep)
    assert len(rests) == 2  # a step longer than the period is followed at once


def test_a_step_over_budget_is_refused_naming_the_rate_it_can_hold():
    _, times = timed(400.0)
    check = check_rate(times, LoopConfig(rate_hz=5.0))
    with pytest.raises(UserError, match=r"400 ms .* over 80% of the 200 ms budget at 5 Hz .*; it can hold 2.00 Hz "
                                         r"with that headroom: pass --rate 2, or run it on a GPU"):
        require_holdable(check, ActionConfig(), "CPUExecutionProvider")


def test_a_step_slower_than_a_velocity_commands_life_is_pointed_to_displacement_mode():
    _, times = timed(4000.0)  # Grounded SAM2 on a CPU: seconds per step
    check = check_rate(times, LoopConfig(rate_hz=5.0))
    with pytest.raises(UserError, match=r"pass --rate 0.2 --set action.mode=displacement"):
        require_holdable(check, ActionConfig(ttl_s=0.6), "CPUExecutionProvider")


def test_a_median_that_leaves_the_slower_steps_no_room_in_the_budget_is_refused():
    # 184 ms of a 200 ms period: it "fits", but a step in twenty over the budget stops the robot
    _, times = timed(184.0)
    check = check_rate(times, LoopConfig(rate_hz=5.0))
    assert not check.fits and check.safe_rate_hz == 4.34  # 1000 / 184 * 0.8, in hundredths
    with pytest.raises(UserError, match=r"over 80% of the 200 ms budget .* pass --rate 4.34"):
        require_holdable(check, ActionConfig(), "CPUExecutionProvider")
    assert check_rate(times, LoopConfig(rate_hz=5.0, startup_headroom=1.0)).fits  # the headroom is a setting
    with pytest.raises(ValueError, match="startup_headroom"):
        LoopConfig(startup_headroom=0.0)


def test_a_mock_runs_where_its_median_step_takes_its_share_of_the_period_unless_commands_would_expire():
    _, times = timed(136.0)  # fits a robot's 80% of 200 ms, not the mock's 60%
    check = check_rate(times, LoopConfig(rate_hz=5.0))
    assert check.fits and adapted_rate(check, ActionConfig(), 0.6) == 4.41  # 1000 / 136 * 0.6
    _, quick = timed(100.0)
    assert adapted_rate(check_rate(quick, LoopConfig(rate_hz=5.0)), ActionConfig(), 0.6) is None  # 5 Hz is kept
    assert adapted_rate(check, ActionConfig(), 0.0) is None  # mock.adapt_headroom 0: never
    with pytest.raises(ValueError, match="mock.adapt_headroom must be in"):
        MockConfig(adapt_headroom=1.5)
    _, grounded = timed(4000.0)  # 0.15 Hz: velocity commands live 0.6 s, so only displacement mode can run it
    assert adapted_rate(check_rate(grounded, LoopConfig(rate_hz=5.0)), ActionConfig(ttl_s=0.6), 0.6) is None
    assert adapted_rate(check_rate(grounded, LoopConfig(rate_hz=5.0)), ActionConfig(mode="displacement"), 0.6) == 0.15


def test_a_tighter_budget_than_the_period_is_what_the_step_must_meet():
    _, times = timed(120.0)
    assert check_rate(times, LoopConfig(rate_hz=5.0)).fits
    assert not check_rate(times, LoopConfig(rate_hz=5.0, budget_ms=100)).fits


def test_a_step_too_quick_for_the_clock_holds_any_rate():
    check = check_rate([0.0, 0.0, 0.0], LoopConfig(rate_hz=5.0))
    assert check.fits and check.safe_rate_hz == float("inf") and adapted_rate(check, ActionConfig(), 0.6) is None


def test_one_slow_step_among_fast_ones_does_not_refuse_the_bundle():
    check = check_rate([30.0, 900.0, 31.0], LoopConfig(rate_hz=5.0))
    assert check.fits and check.max_ms == 900.0
