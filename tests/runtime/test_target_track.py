"""Following the target's masks over steps: stray blobs dropped, brief misses held, a lost target re-found."""

import numpy as np
import pytest

from runtime.geometry import CameraGeometry, GeometrySpec, geometry_features
from runtime.target_track import TargetTracker, TrackingConfig

# Two 90-degree views, front and left: 100 px wide, so 0.9 degrees a column near the centre.
SPEC = GeometrySpec(cameras=(CameraGeometry("front", 0.0, 90.0), CameraGeometry("left", 90.0, 90.0)),
                    columns=4, bearing_bins=8)


def box(x0, y0, x1, y1, mask=None):
    mask = np.zeros((100, 100), bool) if mask is None else mask.copy()
    mask[y0:y1, x0:x1] = True
    return mask


CHAIR = box(40, 40, 60, 80)  # 800 px, straight ahead
BLOB = box(20, 10, 25, 15)  # 25 px, about 20 degrees left of the chair's span


def test_a_small_blob_far_from_the_target_is_dropped_on_the_first_step():
    tracker = TargetTracker(SPEC)
    out = tracker.update({"front": CHAIR, "left": box(70, 50, 76, 56)})  # 36 px in the other view
    assert np.array_equal(out["front"], CHAIR)
    assert out["left"] is None


def test_a_small_piece_beside_the_target_is_kept():
    leg = box(42, 84, 44, 90, CHAIR)  # a foot cut off from the seat, under it
    out = TargetTracker(SPEC).update({"front": leg, "left": None})
    assert np.array_equal(out["front"], leg)


def test_a_component_not_much_smaller_than_the_largest_is_kept_with_no_target_followed():
    second = box(0, 40, 15, 80)  # 600 px, 75% of the chair, far left in the other view
    out = TargetTracker(SPEC).select({"front": CHAIR, "left": second})
    assert np.array_equal(out["left"], second)


def test_once_followed_a_blob_away_from_the_target_is_dropped_however_large():
    tracker = TargetTracker(SPEC)
    tracker.update({"front": CHAIR, "left": None})
    big = box(0, 0, 30, 100)  # 3,000 px in the left view, 45-90 degrees from the chair
    out = tracker.update({"front": box(42, 40, 62, 80), "left": big})
    assert out["left"] is None
    assert np.array_equal(out["front"], box(42, 40, 62, 80))


def test_the_target_moving_a_few_degrees_a_step_is_followed_into_the_next_view():
    tracker = TargetTracker(SPEC)
    for x0 in range(40, -1, -10):  # drifting left, 9 degrees a step, until it sits at the front view's edge
        out = tracker.update({"front": box(x0, 40, x0 + 20, 80), "left": None})
        assert out["front"] is not None
    out = tracker.update({"front": box(0, 40, 10, 80), "left": box(90, 40, 100, 80)})
    assert out["left"] is not None  # the left view's right edge looks where the front's left edge does


def test_a_vanished_view_is_held_for_hold_steps_then_let_go():
    tracker = TargetTracker(SPEC, TrackingConfig(hold_steps=2))
    tracker.update({"front": CHAIR, "left": None})
    for _ in range(2):
        out = tracker.update({"front": None, "left": None})
        assert np.array_equal(out["front"], CHAIR)
    assert tracker.update({"front": None, "left": None})["front"] is None


def test_a_held_view_ends_as_soon_as_the_target_is_seen_again():
    tracker = TargetTracker(SPEC, TrackingConfig(hold_steps=1))
    tracker.update({"front": CHAIR, "left": None})
    tracker.update({"front": None, "left": None})
    moved = box(44, 40, 64, 80)
    assert np.array_equal(tracker.update({"front": moved, "left": None})["front"], moved)
    # the hold counter started again: one more miss is held at the new mask
    assert np.array_equal(tracker.update({"front": None, "left": None})["front"], moved)


def test_a_mask_at_the_side_edge_that_vanishes_is_leaving_the_view_and_is_not_held():
    tracker = TargetTracker(SPEC)
    tracker.update({"front": box(0, 40, 12, 80), "left": box(88, 40, 100, 80)})
    out = tracker.update({"front": None, "left": box(80, 40, 100, 80)})
    assert out["front"] is None and out["left"] is not None


def test_a_target_gone_from_where_it_was_is_found_afresh_elsewhere():
    tracker = TargetTracker(SPEC, TrackingConfig(hold_steps=0))
    tracker.update({"front": CHAIR, "left": None})
    elsewhere = box(10, 30, 40, 80)  # in the left view only: 60+ degrees from the chair's last span
    out = tracker.update({"front": None, "left": elsewhere})
    assert np.array_equal(out["left"], elsewhere) and out["front"] is None
    assert tracker.following


def test_a_blob_while_the_target_is_missed_is_not_taken_for_it():
    tracker = TargetTracker(SPEC)
    tracker.update({"front": CHAIR, "left": None})
    out = tracker.update({"front": None, "left": box(10, 10, 40, 40)})
    assert np.array_equal(out["front"], CHAIR)  # held
    assert out["left"] is None


def test_select_reads_and_keeps_no_history():
    tracker = TargetTracker(SPEC)
    tracker.update({"front": CHAIR, "left": None})
    goal = box(0, 30, 30, 90)
    assert np.array_equal(tracker.select({"front": None, "left": goal})["left"], goal)
    assert tracker.update({"front": None, "left": None})["front"] is not None  # the hold of the step before


def test_reset_forgets_the_target():
    tracker = TargetTracker(SPEC)
    tracker.update({"front": CHAIR, "left": None})
    tracker.reset()
    assert not tracker.following
    assert tracker.update({"front": None, "left": None}) == {"front": None, "left": None}


def test_disabled_tracking_passes_the_masks_through():
    tracker = TargetTracker(SPEC, TrackingConfig(enabled=False))
    masks = {"front": CHAIR, "left": box(70, 50, 76, 56)}
    out = tracker.update(masks)
    assert out["front"] is CHAIR and out["left"] is masks["left"]


def test_a_dropped_blob_leaves_the_features_of_the_target_alone():
    tracker = TargetTracker(SPEC)
    alone = geometry_features({"front": CHAIR, "left": None}, SPEC)
    with_blob = geometry_features(tracker.update({"front": CHAIR | BLOB, "left": box(70, 50, 76, 56)}), SPEC)
    # BLOB is 20 degrees from the chair's span: within the gate, so it stays; the other view's goes.
    assert with_blob[SPEC.view_features:2 * SPEC.view_features].sum() == 0
    assert not np.array_equal(alone, with_blob)
    clean = geometry_features(TargetTracker(SPEC).update({"front": CHAIR, "left": box(70, 50, 76, 56)}), SPEC)
    assert np.array_equal(alone, clean)


@pytest.mark.parametrize("field, value", [("gate_deg", 0.0), ("hold_steps", -1), ("min_component_share", 1.5),
                                          ("edge_share", 0.5)])
def test_invalid_settings_are_refused(field, value):
    with pytest.raises(ValueError, match="tracking"):
        TrackingConfig(**{field: value})
