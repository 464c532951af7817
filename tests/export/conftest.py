"""Fixtures of the export tests: camera-like frames on disk and a tiny ResNet18 checkpoint."""

import numpy as np
import pytest

from policy import save_checkpoint
from tests.conftest import tiny_policy


def room_image(rng, size=(64, 64)) -> np.ndarray:
    """A smooth picture with a few blocks of colour: closer to camera frames than noise."""
    height, width = size
    y, x = np.mgrid[0:height, 0:width] / max(size)
    image = np.stack([0.5 + 0.4 * np.sin(6 * x + rng.uniform(0, 6)), 0.4 + 0.3 * y, 0.3 + 0.3 * np.cos(5 * y * x)], -1)
    for _ in range(3):
        top, left = rng.integers(0, height - 16), rng.integers(0, width - 16)
        image[top:top + 16, left:left + 16] = rng.uniform(0, 1, 3)
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)


@pytest.fixture(scope="session")
def images_dir(tmp_path_factory):
    rng = np.random.default_rng(0)
    out = tmp_path_factory.mktemp("frames")
    import cv2

    for index in range(48):
        cv2.imwrite(str(out / f"frame_{index:03d}.png"), room_image(rng)[:, :, ::-1])
    return out


@pytest.fixture(scope="session")
def resnet_checkpoint(tmp_path_factory):
    return save_checkpoint(tiny_policy("resnet18", seed=3), tmp_path_factory.mktemp("ckpt") / "r18.pt")
