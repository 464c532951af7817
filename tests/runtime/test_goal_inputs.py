"""A goal directory's views are checked as they are read (runtime/goal.py ``GoalImageSchema``): each a
regular 8-bit image file of a camera's size, or one line naming the file before any driver is made."""

import os

import cv2
import numpy as np
import pytest

from configs.errors import UserError
from runtime.goal import GOAL_IMAGE, load_goal_dir

VIEWS = ("front", "left", "right", "back")


def goal_dir(tmp_path, front=None):
    directory = tmp_path / "goal"
    directory.mkdir()
    for view in VIEWS:
        cv2.imwrite(str(directory / f"{view}.png"), np.full((64, 64, 3), 90, np.uint8))
    if front is not None:
        (directory / "front.png").unlink()
        front(directory / "front.png")
    return directory


BAD = {
    "16-bit": (lambda p: cv2.imwrite(str(p), np.full((64, 64), 40000, np.uint16)), "is uint16 (16-bit): save it as 8-bit"),
    "one-pixel": (lambda p: cv2.imwrite(str(p), np.zeros((1, 1, 3), np.uint8)), "is 1x1: each side must be 8 to 8192"),
    "not-an-image": (lambda p: p.write_bytes(b"GIF89a not really"), "cannot be read: is it an image file?"),
    "fifo": (lambda p: os.mkfifo(p), "is not a regular file"),
    "directory": (lambda p: p.mkdir(), "is not a regular file"),
}


def test_a_good_goal_directory_loads_as_rgb_views(tmp_path):
    images = load_goal_dir(goal_dir(tmp_path), VIEWS)
    assert set(images) == set(VIEWS) and all(i.shape == (64, 64, 3) and i.dtype == np.uint8 for i in images.values())


@pytest.mark.parametrize("name", sorted(BAD))
def test_a_goal_view_that_is_not_a_cameras_image_is_refused_naming_it(tmp_path, name):
    make, message = BAD[name]
    with pytest.raises(UserError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_goal_dir(goal_dir(tmp_path, make), VIEWS)


def test_lm_run_refuses_a_bad_goal_before_any_driver_is_made(tiny_bundle, tmp_path, capsys, no_driver):
    from runtime.cli import main

    directory = goal_dir(tmp_path, BAD["16-bit"][0])
    assert main(["--mock", "--model", str(tiny_bundle), "--goal", str(directory), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "save it as 8-bit" in err


def test_the_limits_are_a_cameras():
    assert GOAL_IMAGE.min_side == 8 and GOAL_IMAGE.max_side == 8192 and GOAL_IMAGE.max_bytes == 64 << 20
