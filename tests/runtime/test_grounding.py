"""The numpy glue of Grounded SAM2: box choice and the object-centric features."""

import numpy as np
import pytest
import torch

from runtime.grounded.features import (
    Detection,
    adaptive_avg_pool2d,
    choose_box,
    goal_reached,
    iou,
    merge_overlapping,
    object_features,
)


def test_iou_of_hand_computed_boxes():
    assert iou((0, 0, 2, 2), (0, 0, 2, 2)) == 1.0
    assert iou((0, 0, 2, 2), (1, 0, 3, 2)) == pytest.approx(2 / 6)
    assert iou((0, 0, 1, 1), (2, 2, 3, 3)) == 0.0
    assert iou((0, 0, 0, 0), (0, 0, 0, 0)) == 0.0  # empty boxes, no division by zero


def test_overlapping_boxes_merge_into_the_largest_with_the_best_score():
    big = Detection((0, 0, 100, 100), 0.5)
    inner = Detection((5, 5, 95, 95), 0.9)
    elsewhere = Detection((200, 0, 260, 60), 0.7)
    other_view = Detection((0, 0, 100, 100), 0.6, view="left")
    merged = merge_overlapping([inner, elsewhere, big, other_view], threshold=0.5)
    assert Detection((0, 0, 100, 100), 0.9) in merged
    assert elsewhere in merged and other_view in merged and len(merged) == 3


def test_the_previous_box_is_followed_over_a_higher_score():
    previous = Detection((10, 10, 50, 50), 0.6)
    near = Detection((12, 10, 52, 50), 0.5)
    far = Detection((200, 10, 240, 50), 0.95)
    assert choose_box([far, near], previous) == near
    assert choose_box([far, near], None) == far  # first step: the best score
    assert choose_box([far], previous) == far  # nothing overlaps: the best score again
    assert choose_box([], previous) is None


@pytest.mark.parametrize("shape", [(3, 5, 7), (2, 37, 50), (1, 16, 16), (4, 1, 64)])
def test_adaptive_pooling_matches_pytorch(shape):
    array = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    expected = torch.nn.functional.adaptive_avg_pool2d(torch.from_numpy(array), (16, 16)).numpy()
    assert np.allclose(adaptive_avg_pool2d(array, (16, 16)), expected, atol=1e-5)


def embeddings(views=4, channels=8, side=8, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(channels, side, side)).astype(np.float32) for _ in range(views)]


def test_no_mask_gives_zeros_and_says_the_object_was_not_found():
    features = object_features(embeddings(), [None, np.zeros((32, 32)), None, None], grid=(4, 4))
    assert not features.found
    assert features.tokens.shape == (1, 8, 4, 4) and not features.tokens.any()


def test_features_are_the_masked_crop_and_the_box_says_where_it_was():
    emb = embeddings()
    mask = np.zeros((32, 32))
    mask[8:16, 16:32] = 1  # rows 2..3, columns 4..7 of the left view's 8x8 grid
    features = object_features(emb, [None, mask, None, None], grid=(2, 4))
    assert features.found
    assert features.box == pytest.approx((12 / 32, 2 / 8, 16 / 32, 4 / 8))  # the left view is columns 8..15
    assert np.allclose(features.tokens[0], emb[1][:, 2:4, 4:8].reshape(8, 2, 4), atol=1e-6)
    # what lies outside the mask does not change the features
    emb[1][:, :2] += 100.0
    emb[0] += 100.0
    assert np.allclose(object_features(emb, [None, mask, None, None], grid=(2, 4)).tokens, features.tokens)


def test_goal_reached_needs_both_the_box_overlap_and_the_centred_mask():
    goal_mask = np.zeros((10, 100))
    goal_mask[:, 40:60] = 1
    shifted = np.roll(goal_mask, 30, axis=1)
    box = (40, 0, 60, 10)
    assert goal_reached(box, box, goal_mask, goal_mask, 0.6, 25)
    assert not goal_reached(box, box, goal_mask, shifted, 0.6, 25)  # centre 30 px off
    assert not goal_reached(box, (50, 0, 70, 10), goal_mask, goal_mask, 0.6, 25)  # IoU 1/3
    assert not goal_reached(box, box, goal_mask, np.zeros_like(goal_mask), 0.6, 25)


def test_a_masks_bounding_box_is_an_oracle_detection():
    from runtime.grounded.features import mask_detection

    mask = np.zeros((10, 20), bool)
    mask[2:5, 7:12] = True
    detection = mask_detection(mask, "left")
    assert detection.box == (7.0, 2.0, 12.0, 5.0) and detection.score == 1.0 and detection.view == "left"
    assert mask_detection(np.zeros((10, 20), bool), "left") is None


def test_the_box_vector_carries_the_found_flag_for_the_head():
    embeddings = [np.ones((4, 8, 8), np.float32)] * 2
    mask = np.zeros((64, 64), bool)
    mask[:32, 32:] = True
    found = object_features(embeddings, [mask, None], grid=(2, 2))
    assert found.box_vector.shape == (1, 5) and found.box_vector[0].tolist() == pytest.approx([0.25, 0.0, 0.5, 0.5, 1.0])
    assert object_features(embeddings, [None, None], grid=(2, 2)).box_vector.tolist() == [[0.0] * 5]
