import numpy as np
import pytest

from runtime.preprocess import prepare_view, stack_views


def test_a_greyscale_frame_becomes_three_equal_channels():
    grey = np.arange(64 * 48, dtype=np.uint8).reshape(48, 64) % 255
    out = prepare_view(grey, (48, 64))
    assert out.shape == (48, 64, 3)
    assert np.array_equal(out[..., 0], grey) and np.array_equal(out[..., 2], grey)


def test_frames_are_resized_to_the_bundle_input():
    assert prepare_view(np.zeros((480, 640, 3), np.uint8), (224, 224)).shape == (224, 224, 3)
    assert prepare_view(np.zeros((10, 10, 1), np.uint8), (20, 30)).shape == (20, 30, 3)


def test_views_are_stacked_in_the_manifest_order():
    images = {v: np.full((8, 8, 3), i, np.uint8) for i, v in enumerate(["back", "front", "left", "right"])}
    stacked = stack_views(images, ("front", "left", "right", "back"), (8, 8))
    assert [int(stacked[i, 0, 0, 0]) for i in range(4)] == [1, 2, 3, 0]


def test_a_missing_view_or_bad_frame_is_named():
    with pytest.raises(KeyError, match="back"):
        stack_views({"front": np.zeros((8, 8, 3), np.uint8)}, ("front", "back"), (8, 8))
    with pytest.raises(ValueError, match="uint8"):
        prepare_view(np.zeros((8, 8, 3), np.float32), (8, 8))
