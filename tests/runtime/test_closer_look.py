"""A closer look: a chair too small for the segmenter at its input size is found in the horizon band magnified."""

import math

import cv2
import numpy as np
import pytest

from runtime.geometry import CameraGeometry, ground_point, horizon_row
from runtime.segmenter import SegmenterStage, horizon_tiles

GREEN = (40, 160, 60)
INPUT = (56, 56)
#: The fake segmenter finds a green blob only from this many pixels at its input size.
MIN_AREA = 60


class _Input:
    name = "views"


class SizeLimitedSession:
    """An onnxruntime-like session: logits +4 on green blobs of at least MIN_AREA pixels, -4 elsewhere,
    as a small segmenter that misses what is too small at its input size."""

    def __init__(self) -> None:
        self.batches: list[int] = []

    def get_inputs(self):
        return [_Input()]

    def run(self, _outputs, feeds):
        batch = feeds["views"]
        self.batches.append(len(batch))
        out = np.full((len(batch), 1) + batch.shape[1:3], -4.0, np.float32)
        for i, image in enumerate(batch):
            green = (np.abs(image.astype(int) - GREEN).max(-1) < 30).astype(np.uint8)
            count, labels, stats, _ = cv2.connectedComponentsWithStats(green, connectivity=8)
            for label in range(1, count):
                if stats[label, cv2.CC_STAT_AREA] >= MIN_AREA:
                    out[i, 0][labels == label] = 4.0
        return [out]


INFO = {"categories": ["chair"], "vocabulary": {}, "input": {"height": INPUT[0], "width": INPUT[1]}}


def stage() -> SegmenterStage:
    return SegmenterStage(SizeLimitedSession(), INFO, threshold=0.5, min_pixels=5)


def view_with_chair(top: int, left: int, side: int, size=(56, 56)) -> np.ndarray:
    image = np.full(size + (3,), 90, np.uint8)
    image[top:top + side, left:left + side] = GREEN
    return image


def test_tiles_centre_a_band_on_the_horizon_and_cover_the_width_overlapping_by_half():
    tiles = horizon_tiles(224, 224, 100.0, 2)
    assert [t[1] for t in tiles] == [0, 56, 112] and {t[2:] for t in tiles} == {(112, 112)}
    assert {t[0] for t in tiles} == {44}  # 100 - 112 / 2
    wide = horizon_tiles(240, 320, 120.0, 3)
    assert len(wide) == 5 and wide[0][1] == 0 and wide[-1][1] + wide[-1][3] == 320
    lefts = [t[1] for t in wide]
    assert all(abs((b - a) - wide[0][3] / 2) <= 1 for a, b in zip(lefts, lefts[1:]))


@pytest.mark.parametrize("row", [-500.0, 0.0, 239.0, 900.0])
def test_the_band_stays_inside_the_image_wherever_the_horizon_is(row):
    for top, left, height, width in horizon_tiles(240, 320, row, 2):
        assert 0 <= top and top + height <= 240 and 0 <= left and left + width <= 320


def test_the_horizon_row_parts_the_rays_that_meet_the_floor_from_those_that_do_not():
    for pitch in (0.0, 7.0, 30.0):
        cam = CameraGeometry("front", 0.0, 110.0, pitch, 0.55)
        row = horizon_row(cam, 224, 224)
        focal = 112 / math.tan(math.radians(55))
        below, above = (row + 2 - 112) / focal, (row - 2 - 112) / focal
        assert ground_point(cam, 0.0, below, 1e9)[2] and not ground_point(cam, 0.0, above, 1e9)[2]
    assert horizon_row(CameraGeometry("front", 0.0, 110.0, 0.0, 0.55), 224, 224) == 112


def test_a_chair_too_small_at_the_input_size_is_found_where_it_is_by_a_closer_look():
    segmenter = stage()
    image = view_with_chair(24, 30, 6)  # 36 pixels: under MIN_AREA at the input size, 144 magnified twice
    assert segmenter.masks({"front": image}, ["front"])["front"] is None
    mask = segmenter.closer_look({"front": image}, ["front"], {"front": 28.0}, 2)["front"]
    chair = np.zeros(image.shape[:2], bool)
    chair[24:30, 30:36] = True
    assert mask is not None and (mask & chair).sum() / (mask | chair).sum() > 0.6
    assert segmenter.session.batches[-1] == 3  # the view's three tiles in one run


def test_a_chair_on_a_tiles_seam_is_whole_in_the_tile_across_it():
    segmenter = stage()
    image = view_with_chair(25, 25, 6)  # across x = 28, the first tile's right edge
    mask = segmenter.closer_look({"front": image}, ["front"], {"front": 28.0}, 2)["front"]
    assert mask is not None and mask[25:31, 25:31].mean() > 0.8


def test_nothing_is_found_outside_the_horizon_band():
    segmenter = stage()
    image = view_with_chair(2, 30, 6)  # high above the band of rows 14 to 42
    assert segmenter.closer_look({"front": image}, ["front"], {"front": 28.0}, 2)["front"] is None


def test_every_views_tiles_go_in_one_run_and_each_mask_comes_back_at_its_views_size():
    segmenter = stage()
    images = {"front": view_with_chair(24, 30, 6, (56, 80)), "back": np.full((40, 40), 90, np.uint8)}
    masks = segmenter.closer_look(images, ["front", "back"], {"front": 28.0, "back": 20.0}, 2)
    assert segmenter.session.batches == [6]
    assert masks["front"] is not None and masks["front"].shape == (56, 80) and masks["back"] is None
