"""Several chairs in view: the masks cut into objects, the goal's object chosen, and followed by
place and appearance; two alike with nothing to tell them apart hold the robot."""

import numpy as np
import pytest

from runtime.geometry import CameraGeometry, GeometrySpec
from runtime.instances import Part, appearance, colour_word, group_parts, matches_colour
from runtime.safety import EVENTS, Consequence, Event
from runtime.target_track import TargetTracker, TrackingConfig

# Two 90-degree views, front and left, 100 px wide: the left view's right edge is the front's left edge.
SPEC = GeometrySpec(cameras=(CameraGeometry("front", 0.0, 90.0), CameraGeometry("left", 90.0, 90.0)),
                    columns=4, bearing_bins=8)
FLOOR = (90, 90, 90)
BLUE, RED, DARK = (30, 60, 200), (200, 40, 30), (25, 25, 25)


def scene(*chairs):
    """Images and masks of both views with chairs drawn as (view, x0, x1, colour) boxes on a grey floor;
    each chair is a coloured back and seat on a dark pedestal, all of it in the category mask."""
    images = {v: np.full((100, 100, 3), FLOOR, np.uint8) for v in SPEC.views}
    masks = {v: np.zeros((100, 100), bool) for v in SPEC.views}
    for view, x0, x1, colour in chairs:
        images[view][30:70, x0:x1] = colour
        images[view][70:85, (x0 + x1) // 2 - 2:(x0 + x1) // 2 + 2] = DARK
        masks[view][30:70, x0:x1] = True
        masks[view][70:85, (x0 + x1) // 2 - 2:(x0 + x1) // 2 + 2] = True
    return {v: (m if m.any() else None) for v, m in masks.items()}, images


def kept_columns(out, view):
    mask = out[view]
    return None if mask is None else (int(np.flatnonzero(mask.any(0))[0]), int(np.flatnonzero(mask.any(0))[-1]) + 1)


def goal_tracker(*chairs, prompt=None, config=None):
    tracker = TargetTracker(SPEC, config or TrackingConfig())
    masks, images = scene(*chairs)
    return tracker, tracker.set_goal(masks, images, prompt)


def test_the_goal_target_is_the_object_the_goal_pose_faces():
    # a red chair far left in the front view, the blue one at its centre: the goal faces the blue one
    tracker, goal = goal_tracker(("front", 5, 20, RED), ("front", 42, 58, BLUE), ("left", 40, 60, RED))
    assert kept_columns(goal, "front") == (42, 58)
    assert goal["left"] is None
    assert tracker.identity.look.share_of("blue") > 0.5


def test_the_prompts_colour_word_picks_among_the_goal_views_objects():
    tracker, goal = goal_tracker(("front", 5, 20, RED), ("front", 42, 58, BLUE), prompt="red chair")
    assert kept_columns(goal, "front") == (5, 20)
    assert tracker.identity.note == ""


def test_a_colour_word_no_object_has_is_said_and_the_facing_object_kept():
    tracker, goal = goal_tracker(("front", 5, 20, RED), ("front", 42, 58, BLUE), prompt="green chair")
    assert kept_columns(goal, "front") == (42, 58)
    assert "no object in the goal views is green" in tracker.identity.note


def test_on_greyscale_cameras_the_colour_word_is_ignored_and_said():
    tracker = TargetTracker(SPEC)
    masks, images = scene(("front", 5, 20, RED), ("front", 42, 58, BLUE))
    grey = {v: np.ascontiguousarray(im[..., 1]) for v, im in images.items()}
    goal = tracker.set_goal(masks, grey, "red chair")
    assert kept_columns(goal, "front") == (42, 58)
    assert "not checked: the cameras are greyscale" in tracker.identity.note


def test_a_chair_across_a_view_seam_is_one_object_and_kept_whole():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    # the robot has turned: the chair now straddles the seam (front's left edge, left's right edge)
    masks, images = scene(("front", 0, 8, BLUE), ("left", 92, 100, BLUE), ("front", 70, 85, RED))
    out = tracker.update(masks, images)
    assert kept_columns(out, "front") == (0, 8) and kept_columns(out, "left") == (92, 100)
    parts = [p for ps in tracker._split(masks)[1].values() for p in ps]
    assert len(group_parts(parts, np.radians(3.0))) == 2  # the seam chair (both halves) and the red one


def test_a_distractor_of_another_colour_where_the_target_is_refused_by_appearance():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    tracker.update(*scene(("front", 40, 56, BLUE)))
    # the target is hidden behind a red chair at the same bearing: its last mask is held, the red one is not taken
    out = tracker.update(*scene(("front", 38, 58, RED)))
    assert kept_columns(out, "front") == (40, 56)
    assert tracker.ambiguous == ""


def test_a_same_colour_distractor_elsewhere_is_refused_by_place_while_the_target_is_followed():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    tracker.update(*scene(("front", 44, 60, BLUE)))
    out = tracker.update(*scene(("front", 46, 62, BLUE), ("left", 10, 26, BLUE)))  # a blue twin 80 deg away
    assert kept_columns(out, "front") == (46, 62)
    assert out["left"] is None
    assert tracker.ambiguous == ""


def test_two_alike_objects_with_no_place_to_tell_them_apart_are_ambiguous_and_hold_the_robot():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    out = tracker.update(*scene(("front", 5, 20, BLUE), ("front", 80, 95, BLUE)))  # nothing followed yet
    assert out == {"front": None, "left": None}
    assert "2 objects" in tracker.ambiguous and "look like the target" in tracker.ambiguous
    assert EVENTS[Event.TARGET_AMBIGUOUS] == Consequence.HOLD


def test_a_lost_target_is_found_again_by_appearance_not_size():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    tracker.update(*scene(("front", 42, 58, BLUE)))
    for _ in range(TrackingConfig().hold_steps + 1):  # gone: a red chair only, far away
        tracker.update(*scene(("left", 30, 60, RED)))
    out = tracker.update(*scene(("left", 20, 70, RED), ("front", 80, 88, BLUE)))  # the red one is larger
    assert kept_columns(out, "front") == (80, 88) and out["left"] is None


def test_a_target_whose_mask_runs_into_another_chairs_is_cut_out_by_its_colours():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    # at the start, the blue chair and a red one touching it are one blob: unlike the target as a whole
    out = tracker.update(*scene(("front", 30, 50, BLUE), ("front", 50, 70, RED)))
    assert kept_columns(out, "front") == (30, 50) and tracker.ambiguous == ""
    out = tracker.update(*scene(("front", 32, 52, BLUE), ("front", 52, 72, RED)))  # and while it is followed
    assert kept_columns(out, "front") == (32, 52)


def test_cutting_by_colour_takes_no_other_chair_for_the_target_and_can_be_turned_off():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    out = tracker.update(*scene(("front", 30, 50, RED)))  # its dark pedestal is the target's colour, not its look
    assert out == {"front": None, "left": None}
    tracker, _ = goal_tracker(("front", 42, 58, BLUE), config=TrackingConfig(split_mass=0.0))
    assert tracker.update(*scene(("front", 30, 50, BLUE), ("front", 50, 70, RED))) == {"front": None, "left": None}


def test_without_images_the_tracker_cannot_tell_chairs_apart_and_keeps_both_as_before():
    tracker, _ = goal_tracker(("front", 42, 58, BLUE))
    masks, _ = scene(("front", 42, 58, BLUE), ("front", 5, 20, RED))
    out = tracker.update(masks)  # lm-train's rollouts: masks only
    assert kept_columns(out, "front") == (5, 58)


def test_identity_off_keeps_every_chair_near_the_largest():
    tracker, goal = goal_tracker(("front", 42, 58, BLUE), ("front", 5, 25, RED),
                                 config=TrackingConfig(identity=False))
    assert kept_columns(goal, "front") == (5, 58)


@pytest.mark.parametrize("colour, word, expected", [(BLUE, "blue", True), (RED, "blue", False), (RED, "red", True),
                                                     ((128, 128, 128), "grey", True), (BLUE, "grey", False)])
def test_colour_words_against_what_the_pixels_are(colour, word, expected):
    image = np.full((40, 40, 3), FLOOR, np.uint8)
    image[0] = (90, 120, 90)  # a colour camera's view, whatever the object's colour
    image[10:30, 10:30] = colour
    assert matches_colour(appearance(image, image[..., 0] == colour[0]), word) is expected


def test_the_prompts_colour_word():
    assert colour_word("the Grey chair") == "grey"
    assert colour_word("chair") is None


def test_appearance_distance_tells_colours_apart_and_ignores_a_dark_frame():
    mask = np.ones((40, 40), bool)
    blue, red = np.full((40, 40, 3), BLUE, np.uint8), np.full((40, 40, 3), RED, np.uint8)
    blue_on_black = blue.copy()
    blue_on_black[25:] = DARK  # a third of it the pedestal
    look = appearance(blue, mask)
    assert look.distance(appearance(blue_on_black, mask)) < 0.3
    assert look.distance(appearance(red, mask)) > 0.9


def test_parts_in_one_view_with_overlapping_spans_are_one_object():
    a = Part("front", 1, 100, 0.0, 0.1)
    b = Part("front", 2, 10, 0.05, 0.02)  # a leg under the seat
    c = Part("front", 3, 50, 0.8, 0.05)  # another chair, 40 deg away
    groups = group_parts([a, b, c], 0.05)
    assert sorted(len(g.parts) for g in groups) == [1, 2]


def test_two_chairs_side_by_side_in_one_view_are_two_objects_though_their_spans_touch():
    # the target at the goal's centre, and a red chair behind it whose span begins where the target's ends
    masks, images = scene(("front", 40, 58, BLUE))
    masks["front"][5:25, 59:75] = True
    images["front"][5:25, 59:75] = RED
    tracker = TargetTracker(SPEC)
    goal = tracker.set_goal(masks, images)
    assert kept_columns(goal, "front") == (40, 58)
    assert tracker.identity.look.share_of("blue") > 0.5


def test_specks_between_two_chairs_do_not_join_them_into_one_object():
    # 5 columns apart (over merge_deg), with two 2-pixel specks of mask in the gap, a column apart
    masks, images = scene(("front", 40, 58, BLUE), ("front", 63, 80, RED))
    masks["front"][50:52, 59] = masks["front"][50:52, 61] = True
    tracker = TargetTracker(SPEC)
    goal = tracker.set_goal(masks, images)
    assert kept_columns(goal, "front") == (40, 58)
    labels, parts = tracker._split(masks)
    assert sorted(i.area for i in tracker.instances(labels, parts, images)) == [740, 780]  # the specks are none


def two_tone(masks_images, view, x0, x1):
    """The chair drawn at (view, x0, x1) with its seat (the lowest quarter of it) red."""
    masks, images = masks_images
    images[view][60:70, x0:x1] = RED
    return masks, images


def test_a_near_twin_seen_while_the_target_is_not_is_the_goals_other_chair_not_the_target():
    # the goal: the target (blue, a red seat) it faces, and an all-blue twin in the left view
    tracker = TargetTracker(SPEC)
    tracker.set_goal(*two_tone(scene(("front", 42, 58, BLUE), ("left", 40, 56, BLUE)), "front", 42, 58))
    twin = scene(("front", 20, 36, BLUE))
    assert tracker.identity.look.distance(appearance(twin[1]["front"], twin[0]["front"])) < TrackingConfig().appearance_accept
    assert tracker.update(*twin) == {"front": None, "left": None}  # like the target, but more like the twin
    assert tracker.ambiguous == ""
    out = tracker.update(*two_tone(scene(("front", 20, 36, BLUE), ("front", 60, 76, BLUE)), "front", 60, 76))
    assert kept_columns(out, "front") == (60, 76)


def test_a_near_twin_beside_the_followed_target_is_left_out():
    tracker = TargetTracker(SPEC)
    tracker.set_goal(*two_tone(scene(("front", 42, 58, BLUE), ("left", 40, 56, BLUE)), "front", 42, 58))
    tracker.update(*two_tone(scene(("front", 42, 58, BLUE)), "front", 42, 58))
    out = tracker.update(*two_tone(scene(("front", 42, 58, BLUE), ("front", 64, 78, BLUE)), "front", 42, 58))
    assert kept_columns(out, "front") == (42, 58)
