"""Frame preprocessing with OpenCV: one function from a camera image to the bundle's input.

Used by the runtime every step and by training-data preparation, so the model sees the same
pixels in deployment as in training.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Executor

import cv2
import numpy as np


def shrink(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-averaged downscale to ``size``: a box average by the whole-number part of each axis'
    ratio, then bilinear for the rest (less than 2x, where bilinear aliases little).

    OpenCV's area filter is a plain box average, and fast, at whole-number ratios; a camera's
    480x640 to 224x224 is not one. Halving first (480x640 -> 240x320) and interpolating the small
    rest is as close to one area resize as area-averaging the rest, in less than half the time
    (``python -m bench.resize`` on MAP 2 frames: 0.28 against 0.26 grey levels on average, 0.4
    against 0.9 ms a view; one area resize 1.7 ms).
    """
    height, width = size
    rows, cols = max(1, image.shape[0] // height), max(1, image.shape[1] // width)
    if rows > 1 or cols > 1:
        image = cv2.resize(image, (image.shape[1] // cols, image.shape[0] // rows), interpolation=cv2.INTER_AREA)
    if image.shape[:2] != (height, width):
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)
    return image


def prepare_view(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Any uint8 camera image -> RGB uint8 (H, W, 3) at ``size`` (height, width).

    Greyscale (H, W) or (H, W, 1) images become three equal channels (after resizing: a third of
    the work); downscaling averages areas (no aliasing), upscaling is bilinear.
    """
    if image.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, not {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"frames must be (H, W), (H, W, 1) or (H, W, 3), not {image.shape}")
    height, width = size
    if image.shape[:2] != (height, width):
        if image.shape[0] > height or image.shape[1] > width:
            image = shrink(image, size)
        else:
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    return np.ascontiguousarray(image)


def require_views(images: Mapping[str, np.ndarray], order: Sequence[str]) -> None:
    """``KeyError`` naming the views of ``order`` that ``images`` lacks (the loop stops on it)."""
    missing = [view for view in order if view not in images]
    if missing:
        raise KeyError(f"missing views: {', '.join(missing)}")


def oracle_masks(images: Mapping[str, np.ndarray], views: Sequence[str]) -> dict[str, np.ndarray | None]:
    """The simulator's target mask streams (``<view>_target``, uint8 0/255) -> a boolean mask per
    view, None where it is empty (the target not seen there)."""
    from drivers.base import target_stream

    masks: dict[str, np.ndarray | None] = {}
    for view in views:
        mask = np.asarray(images[target_stream(view)])
        mask = (mask[..., 0] if mask.ndim == 3 else mask) > 127
        masks[view] = mask if mask.any() else None
    return masks


def stack_views(images: Mapping[str, np.ndarray], order: Sequence[str], size: tuple[int, int],
                pool: Executor | None = None) -> np.ndarray:
    """The views in the bundle's order as one (V, H, W, 3) uint8 array (the encoder's input).

    With ``pool`` the views are resized on its threads (OpenCV releases the GIL): four 480x640
    camera images to 224x224 take about 1 ms either way with ``shrink``'s bilinear rest (with an
    area-averaged rest, 5.4 ms in one thread and 3.5 on two), with the same pixels.
    """
    require_views(images, order)
    out = np.empty((len(order), size[0], size[1], 3), dtype=np.uint8)

    def fill(index: int) -> None:
        out[index] = prepare_view(images[order[index]], size)

    if pool is None:
        for index in range(len(order)):
            fill(index)
    else:
        list(pool.map(fill, range(len(order))))
    return out
