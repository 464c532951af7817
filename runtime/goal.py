"""Goal view sets on disk: one image per view, named by the view (``front.png``, ``left.jpg`` ...)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from configs.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def load_goal_dir(directory: str | Path, views: tuple[str, ...]) -> dict[str, np.ndarray]:
    """RGB images of each view from ``directory``; a missing or unreadable view is named."""
    directory = Path(directory)
    if not directory.is_dir():
        raise UserError(f"goal directory {directory} does not exist: record one with --record-goal DIR")
    images = {}
    for view in views:
        candidates = [directory / f"{view}{suffix}" for suffix in IMAGE_SUFFIXES]
        path = next((p for p in candidates if p.is_file()), None)
        if path is None:
            raise UserError(f"goal directory {directory} has no image for view {view!r} (expected {view}.png or .jpg)")
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise UserError(f"goal image {path} cannot be read: is it an image file?")
        if image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
        elif image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        images[view] = image
    return images


def save_goal_dir(images: Mapping[str, np.ndarray], directory: str | Path) -> Path:
    """Write each view as ``<view>.png`` (RGB in, so colours survive the round trip)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for view, image in images.items():
        bgr = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        cv2.imwrite(str(directory / f"{view}.png"), bgr)
    return directory
