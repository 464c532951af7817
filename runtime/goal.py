"""Goal view sets on disk: one image per view, named by the view (``front.png``, ``left.jpg`` ...)."""

from __future__ import annotations

import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from configs.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


@dataclass(frozen=True)
class GoalImageSchema:
    """What one goal view must be: a regular image file of at most ``max_bytes``, decoded to 8-bit
    grey, RGB or RGBA of ``min_side`` to ``max_side`` pixels a side (a 16-bit PNG, a 1x1 image or a
    100-megapixel one is no camera view)."""

    max_bytes: int = 64 << 20
    min_side: int = 8
    max_side: int = 8192
    channels: tuple[int, ...] = (1, 3, 4)

    def check_file(self, path: Path) -> None:
        try:
            info = path.stat()
        except OSError as exc:
            raise UserError(f"goal image {path} cannot be read: {exc.strerror}") from None
        if not stat.S_ISREG(info.st_mode):
            raise UserError(f"goal image {path} is not a regular file (a FIFO, socket or device): record the goal again")
        if info.st_size > self.max_bytes:
            raise UserError(f"goal image {path} is {info.st_size:,} bytes, more than the {self.max_bytes:,} a view may be")

    def check_image(self, image: np.ndarray, path: Path) -> None:
        if image.dtype != np.uint8:
            raise UserError(f"goal image {path} is {image.dtype} ({image.dtype.itemsize * 8}-bit): save it as 8-bit")
        channels = 1 if image.ndim == 2 else image.shape[2]
        if image.ndim not in (2, 3) or channels not in self.channels:
            raise UserError(f"goal image {path} has {channels} channels: give grey, RGB or RGBA")
        height, width = image.shape[:2]
        if not (self.min_side <= height <= self.max_side and self.min_side <= width <= self.max_side):
            raise UserError(f"goal image {path} is {width}x{height}: each side must be {self.min_side} to "
                            f"{self.max_side} pixels")


GOAL_IMAGE = GoalImageSchema()


def load_goal_dir(directory: str | Path, views: tuple[str, ...]) -> dict[str, np.ndarray]:
    """RGB images of each view from ``directory``; a missing or unreadable view is named."""
    directory = Path(directory)
    if not directory.is_dir():
        raise UserError(f"goal directory {directory} does not exist: record one with --record-goal DIR")
    images = {}
    for view in views:
        candidates = [directory / f"{view}{suffix}" for suffix in IMAGE_SUFFIXES]
        path = next((p for p in candidates if p.exists()), None)
        if path is None:
            raise UserError(f"goal directory {directory} has no image for view {view!r} (expected {view}.png or .jpg)")
        GOAL_IMAGE.check_file(path)
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise UserError(f"goal image {path} cannot be read: is it an image file?")
        GOAL_IMAGE.check_image(image, path)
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
