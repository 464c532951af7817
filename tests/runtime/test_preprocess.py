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


def test_a_camera_frame_shrinks_like_one_area_resize():
    import cv2

    rng = np.random.default_rng(0)
    x = np.arange(640)[None, :, None]
    frame = np.clip(128 + 100 * np.sin(x / 9.0) + rng.integers(-20, 20, (480, 640, 3)), 0, 255).astype(np.uint8)
    out = prepare_view(frame, (224, 224))
    reference = cv2.resize(frame, (224, 224), interpolation=cv2.INTER_AREA)
    assert out.shape == (224, 224, 3)
    assert np.abs(out.astype(int) - reference).mean() < 3  # both average areas: no aliasing


def test_fine_stripes_average_out_on_either_axis_instead_of_aliasing():
    stripes = np.zeros((480, 1280), np.uint8)
    stripes[:, ::3] = 255  # a third of the columns lit: a 3-pixel period no 224-wide image can hold
    camera, wide = stripes[:, :640], stripes  # a camera frame, and one whose width shrinks 5.7x
    # One bilinear resize keeps bands of 0 and 255 (std 84); averaging boxes of the smaller
    # axis' ratio only (2 x 2 for the wide frame) leaves std 42 there.
    for frame, most in ((camera, 50), (wide, 25)):
        out = prepare_view(frame, (224, 224))[..., 0].astype(int)
        assert abs(out.mean() - 85) < 3 and out.std() < most


def test_a_grey_frame_is_resized_before_it_becomes_rgb():
    grey = np.tile(np.arange(640, dtype=np.uint8)[None, :], (480, 1))
    out = prepare_view(grey, (224, 224))
    assert out.shape == (224, 224, 3)
    assert (out[..., 0] == out[..., 1]).all() and (out[..., 1] == out[..., 2]).all()


def test_views_resized_on_a_thread_pool_are_the_same_pixels_and_errors_still_surface():
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(3)
    order = ("front", "left", "right", "back")
    images = {v: rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for v in order}
    with ThreadPoolExecutor(2) as pool:
        assert np.array_equal(stack_views(images, order, (224, 224), pool), stack_views(images, order, (224, 224)))
        with pytest.raises(ValueError, match="uint8"):
            stack_views({**images, "left": images["left"].astype(np.float32)}, order, (224, 224), pool)
