"""The mock's episodes (sim/mock_episodes.py): where each starts, what it reports, and the one line
``lm-run --mock`` makes of it."""

import math
from collections import deque

import pytest

from runtime.cli import outcome_line
from runtime.loop import EpisodeResult
from sim.kinematics import PlanarBody, Pose
from sim.metrics import RELAXED, STRICT
from sim.mock_episodes import EpisodeLog, hard_starts, start_list
from sim.mock_robot import Faults, Inbox
from sim.world import load_world, start_at

WORLD = load_world("map5")
GOAL = (0.0, 0.2, -2.2)


def test_a_start_is_placed_around_the_goal_as_the_thesis_grid_places_it():
    grid = WORLD.starts(GOAL, "test")
    assert [start_at(GOAL, s.radius_m, s.approach_deg, s.heading_deg) for s in grid] == grid
    behind = start_at(GOAL, 1.0, 0.0, 180.0)
    assert math.isclose(math.hypot(behind.pose[0] - GOAL[0], behind.pose[1] - GOAL[1]), 1.0)
    assert math.isclose(abs(math.remainder(behind.pose[2] - GOAL[2], math.tau)), math.pi)


def test_the_hard_starts_have_the_target_beside_or_behind_and_the_first_few_cover_the_grid():
    starts = hard_starts(WORLD, GOAL)
    assert len(starts) == 2 * 7 * 4 and len(set(starts)) == len(starts)
    assert all(abs(s.heading_deg) >= 90 for s in starts)
    first = starts[:7]
    assert {s.approach_deg for s in first} == {-80, -50, -25, 0, 25, 50, 80}
    assert {s.heading_deg for s in first} == {-135, -90, 90, 135} and {s.radius_m for s in first} == {0.5, 1.0}


def test_episodes_start_at_the_given_start_then_at_the_other_hard_ones_or_always_there():
    given = (1.0, 50.0, 135.0)
    several = start_list(WORLD, GOAL, given, None, repeat=False)
    assert several[0] == start_at(GOAL, *given) and several[0] not in several[1:]
    assert len(several) == len(hard_starts(WORLD, GOAL))  # the given one is one of them
    assert start_list(WORLD, GOAL, given, None, repeat=True) == [start_at(GOAL, *given)]
    posed = start_list(WORLD, GOAL, given, (0.5, 0.5, 0.0), repeat=False)
    assert [s.pose for s in posed] == [(0.5, 0.5, 0.0)]


def test_an_episode_reports_its_start_error_criteria_and_path():
    log = EpisodeLog(start_list(WORLD, GOAL, (1.0, 0.0, 180.0), None, repeat=True), GOAL, "MAP 5", "blue chair")
    start = log.start.pose
    log.record((start[0] + 0.5, start[1], start[2]))
    log.record((start[0] + 0.5 + 1e-4, start[1], start[2]))  # too small a move to keep
    assert len(log.paths[-1]) == 2
    at_goal = log.outcome((GOAL[0] + 0.1, GOAL[1], GOAL[2] + math.radians(3)))
    assert at_goal["strict"] and at_goal["relaxed"] and math.isclose(at_goal["translation_m"], 0.1)
    assert at_goal["strict_limits"] == list(STRICT) and at_goal["relaxed_limits"] == list(RELAXED)
    assert at_goal["start"]["label"] == "R 1 m, A +0 deg, O +180 deg" and at_goal["target"] == "blue chair"
    assert at_goal["path_m"] > 0.5
    off = log.outcome((GOAL[0] + 0.25, GOAL[1], GOAL[2] + math.radians(12)))
    assert not off["strict"] and not off["relaxed"]
    assert log.begin(3) == start and log.index == 3 and len(log.paths) == 2  # one start: every episode there
    with pytest.raises(ValueError):
        log.begin(-1)


def test_the_inbox_starts_an_episode_and_refuses_a_bad_number_leaving_the_robot_stopped():
    log = EpisodeLog(start_list(WORLD, GOAL, (1.0, 50.0, 135.0), None, repeat=False), GOAL)
    body = PlanarBody(Pose(*log.start.pose))
    inbox = Inbox(body, Faults(), log)
    assert inbox.fault(b"episode:2")
    assert (body.pose.x, body.pose.y, body.pose.yaw) == log.starts[2].pose and log.index == 2 and not body.moving
    for bad in (b"episode:-1", b"episode:1e9", b"episode:", b"episode:99999999999", b"episode:two"):
        assert inbox.fault(bad)
        assert log.index == 2 and (body.pose.x, body.pose.y, body.pose.yaw) == log.starts[2].pose


def outcome(**changes):
    """What the mock reports for an episode recorded from the default start to 0.18 m, 7.5 deg off."""
    log = EpisodeLog(start_list(WORLD, GOAL, (1.0, 50.0, 135.0), None, repeat=True), GOAL, "MAP 5", "blue chair")
    start = log.start.pose
    for step in range(1, 11):  # a straight 1.6 m path towards the goal, in ten recorded poses
        log.record((start[0] + step * 0.16, start[1], start[2]))
    final = (GOAL[0] + 0.184, GOAL[1], GOAL[2] - math.radians(7.46))
    return {**log.outcome(final), **changes}


def result(outcome_name: str, reason: str = "", steps: int = 46, duration: float = 9.0) -> EpisodeResult:
    return EpisodeResult(outcome=outcome_name, reason=reason, steps=deque(), step_count=steps, duration_s=duration)


def test_the_outcome_line_says_reached_the_error_both_criteria_and_the_time():
    line = outcome_line(1, outcome(), result("reached", "goal_reached: 2 consecutive stop decisions"))
    said, driven = line.rsplit(", ", 1)
    assert said == ("episode 1 in MAP 5 from R 1 m, A +50 deg, O +135 deg: reached the blue chair: 0.18 m and 7.5 deg "
                    "from the goal pose; strict (20 cm, 5 deg) no, relaxed (30 cm, 10 deg) yes; 46 steps in 9.0 s")
    assert driven.endswith(" m driven") and float(driven.split()[0]) >= 1.6  # the recorded path, and on to the end


@pytest.mark.parametrize("loop, reason, relaxed, says", [
    ("reached", "goal_reached", False, "stopped, but not at the goal pose"),
    ("aborted", "target_lost: 10 steps", False, "aborted (target_lost: 10 steps)"),
    ("max_steps", "", True, ": max_steps: "),
])
def test_the_outcome_line_says_when_the_chair_was_not_reached(loop, reason, relaxed, says):
    line = outcome_line(2, outcome(relaxed=relaxed), result(loop, reason))
    assert says in line and "reached the blue chair" not in line
