import numpy as np
import pytest

from runtime.safety import EVENTS, Consequence, Event, InputSnapshot, Supervisor
from runtime.settings import SafetyConfig

VIEWS = ("front", "left", "right", "back")
MOVE = np.array([[0, 0, 5.0], [0, 5.0, 0], [0, 5.0, 0]])  # x positive, y none, yaw none
STOP = np.array([[0, 5.0, 0], [0, 5.0, 0], [0, 5.0, 0]])


def fresh(**ages):
    return {view: ages.get(view, 0.05) for view in VIEWS}


def inputs(supervisor, **kwargs):
    snap = InputSnapshot(elapsed_s=kwargs.pop("elapsed_s", 1.0), step=kwargs.pop("step", 3),
                         frame_ages_s=kwargs.pop("ages", fresh()), **kwargs)
    return supervisor.review_inputs(snap)


def test_fresh_inputs_and_a_confident_output_allow_motion():
    supervisor = Supervisor(SafetyConfig())
    assert inputs(supervisor).allows_motion
    assert supervisor.review_output(MOVE, over_budget=False).allows_motion


def test_a_stale_frame_holds_the_robot():
    verdict = inputs(Supervisor(SafetyConfig(max_frame_age_s=0.5)), ages=fresh(left=0.7))
    assert verdict.reasons() == ["frame_stale"] and verdict.consequence == Consequence.HOLD
    assert "left" in verdict.events[0][1]


def test_a_camera_without_a_frame_holds_the_robot():
    verdict = inputs(Supervisor(SafetyConfig()), ages=fresh(back=None))
    assert verdict.reasons() == ["camera_missing"]


def test_an_undecodable_frame_holds_the_robot():
    verdict = inputs(Supervisor(SafetyConfig()), invalid={"front": "truncated"})
    assert verdict.reasons() == ["frame_invalid"]


def test_a_lost_link_aborts_the_episode():
    verdict = inputs(Supervisor(SafetyConfig()), link_ok=False, link_reason="token gone")
    assert verdict.reasons() == ["link_lost"] and verdict.consequence == Consequence.ABORT


def test_the_episode_time_limit_aborts():
    verdict = inputs(Supervisor(SafetyConfig(max_episode_s=100)), elapsed_s=100.0)
    assert verdict.reasons() == ["episode_timeout"] and verdict.ends_episode


def test_max_steps_ends_the_episode_after_the_last_step():
    supervisor = Supervisor(SafetyConfig(), max_steps=5)
    assert supervisor.review_progress(4).allows_motion
    verdict = supervisor.review_progress(5)
    assert verdict.reasons() == ["max_steps"] and verdict.consequence == Consequence.END


def test_steps_over_budget_hold_and_three_in_a_row_abort():
    supervisor = Supervisor(SafetyConfig(max_consecutive_misses=3))
    assert supervisor.review_output(MOVE, over_budget=True, elapsed_ms=250).reasons() == ["over_budget"]
    assert supervisor.review_output(MOVE, over_budget=False).allows_motion  # the count restarts
    supervisor.review_output(MOVE, over_budget=True)
    supervisor.review_output(MOVE, over_budget=True)
    verdict = supervisor.review_output(MOVE, over_budget=True)
    assert verdict.reasons() == ["over_budget", "too_many_misses"] and verdict.consequence == Consequence.ABORT


@pytest.mark.parametrize("logits", [np.full((3, 3), np.nan), np.array([[0, 1, np.inf]] * 3), np.zeros((1, 9)), np.zeros((3, 2))])
def test_non_finite_or_misshapen_output_holds_the_robot(logits):
    verdict = Supervisor(SafetyConfig()).review_output(logits, over_budget=False)
    assert verdict.reasons() == ["bad_output"] and not verdict.allows_motion


def test_low_confidence_holds_only_when_enabled():
    unsure = np.zeros((3, 3))  # 1/3 each
    assert Supervisor(SafetyConfig()).review_output(unsure, False).allows_motion
    verdict = Supervisor(SafetyConfig(min_confidence=0.5)).review_output(unsure, False)
    assert verdict.reasons() == ["low_confidence"]


def test_two_consecutive_stop_decisions_reach_the_goal():
    supervisor = Supervisor(SafetyConfig(stop_after=2))
    assert supervisor.review_output(STOP, False).allows_motion
    assert supervisor.review_output(MOVE, False).allows_motion  # a move in between restarts the count
    assert supervisor.review_output(STOP, False).allows_motion
    verdict = supervisor.review_output(STOP, False)
    assert verdict.reasons() == ["goal_reached"] and verdict.consequence == Consequence.END


def test_every_event_has_a_consequence():
    assert set(EVENTS) == set(Event)


def test_the_target_lost_for_max_lost_steps_in_a_row_aborts_with_target_lost():
    supervisor = Supervisor(SafetyConfig(max_lost_steps=3))
    verdicts = [supervisor.review_grounding(found) for found in (False, False, True, False, False, False)]
    assert [v.consequence for v in verdicts[:5]] == [Consequence.CONTINUE] * 5  # a found target resets the count
    assert verdicts[5].consequence == Consequence.ABORT and verdicts[5].reasons() == ["target_lost"]
