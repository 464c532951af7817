"""Helpers of the export tests: camera-like pictures."""

import numpy as np


def room_image(rng, size=(64, 64)) -> np.ndarray:
    """A smooth picture with a few blocks of colour: closer to camera frames than noise."""
    height, width = size
    y, x = np.mgrid[0:height, 0:width] / max(size)
    image = np.stack([0.5 + 0.4 * np.sin(6 * x + rng.uniform(0, 6)), 0.4 + 0.3 * y, 0.3 + 0.3 * np.cos(5 * y * x)], -1)
    for _ in range(3):
        top, left = rng.integers(0, height - 16), rng.integers(0, width - 16)
        image[top:top + 16, left:left + 16] = rng.uniform(0, 1, 3)
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)
