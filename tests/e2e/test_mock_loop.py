"""The loop over real Zenoh against lm-mock-robot: motion, every safety stop, and shutdowns."""

import math
import time

import numpy as np
import pytest

from tests.e2e.conftest import STOP, LoopRun, ScriptedPolicy, runtime_config

PERIOD_S = 0.2  # the default 5 Hz
CAMERA_PERIOD_S = 1 / 15
SLACK_S = 0.12  # scheduling on a shared two-core machine


def first_zero_after(observer, t0):
    for item in observer.drain():
        if item.message.stamp_s >= t0 and item.message.x == item.message.y == item.message.yaw == 0.0:
            return item.message.stamp_s
    return None


def motion_after(observer, t0):
    return [r for r in observer.drain() if r.message.stamp_s > t0 and not (r.message.x == r.message.y == r.message.yaw == 0.0)]


def test_commands_arrive_with_their_ttl_and_move_the_mock(mock_robot, observer, tiny_policy_loaded):
    start = observer.state()
    # What this checks is the command's path, not the step's time: a step the shared CI machine
    # stalls past one period is (rightly) replaced by a stop, so the budget here is generous.
    config = runtime_config(mock_robot, observer, loop={"max_steps": 10, "budget_ms": 2000.0})
    with LoopRun(ScriptedPolicy(tiny_policy_loaded), mock_robot, config) as run:
        result = run.wait()
    assert result.outcome == "max_steps" and len(result.steps) == 10
    moves = [r.message for r in observer.drain() if r.message.x > 0]
    assert len(moves) == 10 and all(m.ttl_s == 0.6 and m.mode == "velocity" for m in moves)
    assert [m.seq for m in moves] == sorted(m.seq for m in moves)
    assert observer.received[-1].message.x == 0.0  # the run ends with a stop
    time.sleep(0.2)
    end = observer.state()
    travelled = math.hypot(end["x"] - start["x"], end["y"] - start["y"])
    assert 0.2 < travelled < 0.6  # ~2 s at 0.2 m/s
    assert not end["moving"]


@pytest.mark.parametrize("fault, detectable_after_s", [
    ("corrupt:front", 0.0),
    ("delay:1.0", 0.0),
    ("drop_camera:left", 0.5),
    ("stop_publishing", 0.5),
])
def test_a_camera_fault_sends_a_zero_command_within_one_period(mock_robot, observer, tiny_policy_loaded, fault, detectable_after_s):
    config = runtime_config(mock_robot, observer, loop={"max_steps": 22})
    with LoopRun(ScriptedPolicy(tiny_policy_loaded), mock_robot, config) as run:
        time.sleep(1.5)
        t_fault = observer.fault(fault)
        result = run.wait()
    stopped = first_zero_after(observer, t_fault)
    assert stopped is not None, f"no stop after {fault}"
    assert stopped - t_fault <= detectable_after_s + CAMERA_PERIOD_S + PERIOD_S + SLACK_S
    assert motion_after(observer, stopped + 0.05) == []  # it stays stopped while the fault lasts
    assert set(result.safety_stops) & {"frame_invalid", "frame_stale", "camera_missing"}


def test_a_slow_step_is_discarded_and_three_abort_the_episode(mock_robot, observer, tiny_policy_loaded):
    policy = ScriptedPolicy(tiny_policy_loaded)
    config = runtime_config(mock_robot, observer, loop={"max_steps": 40})
    with LoopRun(policy, mock_robot, config) as run:
        time.sleep(1.0)
        t_slow = time.time()
        policy.delay_s = 0.25
        result = run.wait()
    stopped = first_zero_after(observer, t_slow)
    assert stopped is not None and stopped - t_slow <= 2 * PERIOD_S + 0.25 + SLACK_S
    assert result.outcome == "aborted" and "too_many_misses" in result.reason
    assert result.deadline_misses == 3
    assert motion_after(observer, t_slow + 0.01) == []


@pytest.mark.parametrize("logits", [np.full((3, 3), np.nan), np.zeros((3, 2))], ids=["nan", "misshapen"])
def test_a_bad_model_output_sends_a_zero_command(mock_robot, observer, tiny_policy_loaded, logits):
    policy = ScriptedPolicy(tiny_policy_loaded)
    config = runtime_config(mock_robot, observer, loop={"max_steps": 15})
    with LoopRun(policy, mock_robot, config) as run:
        time.sleep(1.0)
        t_bad = time.time()
        policy.logits = logits
        result = run.wait()
    stopped = first_zero_after(observer, t_bad)
    assert stopped is not None and stopped - t_bad <= PERIOD_S + SLACK_S
    assert result.safety_stops.get("bad_output", 0) >= 3


def test_low_confidence_holds_the_robot_when_enabled(mock_robot, observer, tiny_policy_loaded):
    config = runtime_config(mock_robot, observer, loop={"max_steps": 5}, safety={"min_confidence": 0.9})
    with LoopRun(ScriptedPolicy(tiny_policy_loaded, logits=np.zeros((3, 3))), mock_robot, config) as run:
        result = run.wait()
    assert result.safety_stops == {"low_confidence": 5}
    assert all(r.message.x == r.message.y == r.message.yaw == 0.0 for r in observer.drain())


def test_two_stop_decisions_end_the_episode_as_reached(mock_robot, observer, tiny_policy_loaded):
    config = runtime_config(mock_robot, observer, loop={"max_steps": 50})
    with LoopRun(ScriptedPolicy(tiny_policy_loaded, logits=STOP), mock_robot, config) as run:
        result = run.wait()
    assert result.outcome == "reached" and len(result.steps) == 2


def test_the_episode_time_limit_aborts(mock_robot, observer, tiny_policy_loaded):
    config = runtime_config(mock_robot, observer, safety={"max_episode_s": 1.0})
    with LoopRun(ScriptedPolicy(tiny_policy_loaded), mock_robot, config) as run:
        result = run.wait()
    assert result.outcome == "aborted" and result.reason.startswith("episode_timeout")
    assert 4 <= len(result.steps) <= 7
    assert observer.drain()[-1].message.x == 0.0


def test_a_dead_robot_ends_the_episode_as_link_lost(mock_robot, observer, tiny_policy_loaded):
    config = runtime_config(mock_robot, observer, loop={"max_steps": 100})
    with LoopRun(ScriptedPolicy(tiny_policy_loaded), mock_robot, config) as run:
        time.sleep(1.0)
        t_dead = time.time()
        observer.fault("die")
        result = run.wait()
        ended = time.time()
    assert result.outcome == "aborted" and result.reason.startswith("link_lost")
    assert ended - t_dead < 3.0


def test_hundreds_of_adversarial_commands_over_zenoh_leave_the_mock_up_and_stopped(mock_robot, observer, ieee_floats):
    """tests/wire_payloads.py's commands (random bytes and JSON, one field mutated, deep, oversized,
    stale), put on the live mock's cmd_vel as fast as Zenoh takes them."""
    from hypothesis import HealthCheck, given, settings

    from tests.wire_payloads import adversarial_commands

    observer.state()
    sent = []

    @settings(derandomize=True, database=None, max_examples=400, deadline=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(adversarial_commands)
    def send(payload):
        observer.session.put(observer.keys.cmd_vel, payload)
        sent.append(payload)

    send()
    time.sleep(0.5)
    assert len(sent) == 400 and mock_robot.alive
    state = observer.state()
    assert not state["moving"] and state["last_seq"] == -1  # not one accepted


def test_garbage_on_the_fault_and_command_topics_does_not_bring_the_mock_down(mock_robot, observer):
    observer.state()
    observer.session.put(observer.keys.fault, b"\xff\xfe not utf-8")
    observer.session.put(observer.keys.cmd_vel, b'{"mode": 3, "x": "fast", "seq": [1]}')
    observer.session.put(observer.keys.cmd_vel, b"\xff not json")
    observer.session.put(observer.keys.cmd_vel, b"[1, 2, 3]")
    time.sleep(0.5)
    assert mock_robot.alive
    before = observer.state()["stamp"]
    time.sleep(0.3)
    after = observer.state()
    assert after["stamp"] > before and not after["moving"]  # still publishing, never moved
