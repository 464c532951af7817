"""The final alignment: the heading read from the room's edges against the goal views', and the
turns and steps it takes before a stop goes through."""

import math

import numpy as np
import pytest

from runtime.alignment import STOP, Agreement, AlignmentConfig, FinalAlignment, horizon_share, panorama, panorama_turn
from runtime.geometry import CameraGeometry, GeometrySpec, column_bearings, ground_point

# The mock's rig: four 110-degree views, so neighbouring views overlap.
SPEC = GeometrySpec(cameras=tuple(CameraGeometry(v, yaw, 110.0) for v, yaw in
                                  (("front", 0.0), ("left", 90.0), ("back", 180.0), ("right", -90.0))))
ROOM = np.random.default_rng(3).uniform(0, 2 * math.pi, 60)  # bearings of the room's vertical edges (rad)


def views_at(heading_deg: float, size: int = 120) -> dict[str, np.ndarray]:
    """The four views of a room of dark vertical bars on a light wall, the robot turned by ``heading_deg``."""
    out = {}
    for cam in SPEC.cameras:
        world = column_bearings(SPEC, cam, size) + math.radians(heading_deg)
        apart = np.abs((world[:, None] - ROOM[None, :] + math.pi) % (2 * math.pi) - math.pi).min(1)
        row = np.where(apart < math.radians(1.5), 40, 200).astype(np.uint8)
        out[cam.view] = np.repeat(np.tile(row, (size, 1))[..., None], 3, axis=2)
    return out


NO_MASKS = {v: None for v in SPEC.views}


@pytest.mark.parametrize("turn", [-12.0, -4.0, 0.0, 3.0, 9.0])
def test_a_turn_of_the_robot_is_read_from_the_panorama_of_edges(turn):
    measured, score = panorama_turn(panorama(SPEC, views_at(0.0), NO_MASKS), panorama(SPEC, views_at(turn), NO_MASKS), 30)
    assert measured == pytest.approx(turn, abs=1.0)
    assert score > 0.8


def test_a_room_that_is_not_the_goals_matches_poorly():
    other = np.random.default_rng(4).uniform(0, 2 * math.pi, 60)
    goal = panorama(SPEC, views_at(0.0), NO_MASKS)
    global ROOM
    kept, ROOM = ROOM, other
    try:
        _, score = panorama_turn(goal, panorama(SPEC, views_at(0.0), NO_MASKS), 30)
    finally:
        ROOM = kept
    assert score < AlignmentConfig().min_score


@pytest.mark.parametrize("pitch, size", [(7.0, (240, 320)), (20.0, (480, 640)), (0.0, (120, 160)), (-10.0, (120, 160))])
def test_the_panorama_reads_the_rows_above_the_floor_only(pitch, size):
    """The rows above the share see no floor at all; the rows below it do (the camera geometry's own rays)."""
    cam = CameraGeometry("front", 0.0, 110.0, pitch_deg=pitch, height_m=0.6)
    height, width = size
    share = horizon_share(cam, height, width)
    focal = (width / 2) / math.tan(math.radians(cam.hfov_deg) / 2)
    sees_floor = [ground_point(cam, 0.0, (row + 0.5 - height / 2) / focal, 1e6)[2] for row in range(height)]
    last_above = int(share * height) - 1
    assert not any(sees_floor[:last_above + 1]) and all(sees_floor[last_above + 2:])
    assert (share < 0.5) == (pitch > 0)


def test_a_stop_far_from_the_goal_is_judged_by_the_targets_place_alone(monkeypatch):
    alignment = FinalAlignment(SPEC)
    goal_mask = np.zeros((120, 120), bool)
    goal_mask[60:100, 50:70] = True
    alignment.set_goal(views_at(0.0), {**NO_MASKS, "front": goal_mask})
    monkeypatch.setattr("runtime.alignment.panorama", lambda *a: pytest.fail("the panorama was built"))
    far = np.zeros((120, 120), bool)
    far[40:50, 5:15] = True  # small and off to the left: not where the goal saw it
    assert alignment.step(views_at(0.0), {**NO_MASKS, "front": far}, STOP) is None
    assert not alignment.engaged


class Scripted(FinalAlignment):
    """The alignment's decisions on measurements given step by step (no images needed)."""

    def __init__(self, agreements, config=None):
        super().__init__(SPEC, config)
        self._goal_place = object()  # a goal was set
        self.agreements = list(agreements)

    def measure(self, images, masks, only_if_near=False):
        return self.agreements.pop(0)


def at(centre=0.0, heading=0.0, foot=0.0, score=0.9):
    return Agreement(centre, heading, foot, score)


def test_it_keeps_out_of_the_way_until_the_head_decides_to_stop():
    alignment = Scripted([at(heading=8.0)])
    assert alignment.step({}, {}, (2, 1, 1)) is None and not alignment.engaged


def test_a_stop_on_the_way_far_from_the_goal_is_the_heads_own():
    alignment = Scripted([at(centre=25.0), at(foot=0.3)])
    assert alignment.step({}, {}, STOP) is None
    assert alignment.step({}, {}, STOP) is None
    assert not alignment.engaged and alignment.status == ""


def test_it_centres_the_target_then_swings_round_it_then_steps_to_range_with_a_still_step_after_each_move():
    alignment = Scripted([at(centre=+6.0, heading=-9.0, foot=0.06),  # target left of where the goal saw it
                          at(centre=-5.0, heading=-9.0, foot=0.06),
                          at(centre=0.5, heading=-9.0, foot=0.06),  # turned (ccw) less than the goal's heading
                          at(centre=0.5, heading=+9.0, foot=0.06),
                          at(centre=0.5, heading=1.0, foot=0.06),  # the target's foot lower: too near
                          at(centre=0.5, heading=1.0, foot=-0.06),
                          at(centre=0.5, heading=1.0, foot=0.0)])
    decided = [alignment.step({}, {}, STOP) for _ in range(13)]
    moves = decided[0::2]
    assert decided[1::2] == [STOP] * 6  # a still step after each move
    assert moves == [(1, 1, 2), (1, 1, 0), (1, 0, 1), (1, 2, 1), (0, 1, 1), (2, 1, 1), STOP]
    assert alignment.status.startswith("aligned with the goal views")


def test_where_the_room_does_not_match_the_goal_views_the_stop_goes_back_to_the_head_and_says_why():
    alignment = Scripted([Agreement(0.5, None, 0.0, 0.2)])
    assert alignment.step({}, {}, STOP) is None
    assert "match the goal views' surroundings by 0.20" in alignment.status
    assert alignment.step({}, {}, STOP) is None  # and it stays out of the episode's way


def test_it_gives_the_stop_back_after_max_steps():
    alignment = Scripted([at(heading=9.0)] * 10, AlignmentConfig(max_steps=5))
    decided = [alignment.step({}, {}, STOP) for _ in range(6)]
    assert decided[-1] is None and "not aligned after 5 steps" in alignment.status


def test_a_target_gone_from_the_front_view_ends_the_alignment():
    alignment = Scripted([at(centre=6.0), Agreement(None, 2.0, None, 0.9)])
    assert alignment.step({}, {}, STOP) == (1, 1, 2)
    assert alignment.step({}, {}, STOP) == STOP  # the still step
    assert alignment.step({}, {}, STOP) is None and "not in the front view" in alignment.status


def test_off_it_never_steps_in():
    alignment = Scripted([at(heading=9.0)], AlignmentConfig(enabled=False))
    assert alignment.step({}, {}, STOP) is None
