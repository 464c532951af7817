"""Mask noise: the imperfect masks lm-eval --mask-noise and the recipe use."""

import numpy as np

from sim.mask_noise import MaskNoiseConfig, noisy_mask, noisy_masks


def square():
    mask = np.zeros((64, 64), bool)
    mask[20:40, 20:40] = True
    return mask


def test_dilation_and_erosion_change_the_area_by_the_configured_pixels():
    config = MaskNoiseConfig(max_morph_px=3, drop_view_p=0.0, false_blob_p=0.0)
    areas = {int(noisy_mask(square(), config, np.random.default_rng(seed)).sum()) for seed in range(40)}
    assert min(areas) == 14 * 14 and max(areas) >= 25 * 25 and 400 in areas


def test_a_dropped_view_is_empty_and_a_false_blob_lands_somewhere():
    dropped = noisy_mask(square(), MaskNoiseConfig(drop_view_p=1.0), np.random.default_rng(0))
    assert not dropped.any()
    empty = np.zeros((64, 64), bool)
    blob = noisy_mask(empty, MaskNoiseConfig(max_morph_px=0, drop_view_p=0.0, false_blob_p=1.0), np.random.default_rng(0))
    assert blob.any()


def test_the_same_seed_gives_the_same_noise():
    config = MaskNoiseConfig(max_morph_px=2, drop_view_p=0.3, false_blob_p=0.5)
    masks = {"front": square(), "left": square()}
    a = noisy_masks(masks, config, np.random.default_rng(5))
    b = noisy_masks(masks, config, np.random.default_rng(5))
    assert all(np.array_equal(a[v], b[v]) for v in masks)
