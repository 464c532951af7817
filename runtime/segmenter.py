"""The geometry bundle's own mask stage on the robot: ``segmenter.onnx`` on onnxruntime, no torch.

Four camera views go through the category segmenter in one session run (a batch of four at the
graph's input size, resized as the encoders' inputs are); the prompt's category channel is
thresholded (``grounding.segmenter_threshold`` on its probability) and each mask is resized back
to its view's size, so the geometry features see the masks at the resolution the simulator's
segmentation has. Masks smaller than ``grounding.segmenter_min_pixels`` count as not found.

A step that finds no target looks closer (``closer_look``, ``grounding.segmenter_zoom``): each
view's horizon band, where a far object stands, magnified in overlapping tiles, since a small
segmenter misses a chair a few pixels tall that it finds at twice the size.

The prompt names the category through the bundle's vocabulary: "green chair" -> chair, by its
words; a prompt none of whose words is a category or a vocabulary entry is refused in one line.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence

import cv2
import numpy as np
import onnxruntime as ort

from configs.errors import UserError
from runtime.preprocess import stack_views


def prompt_category(prompt: str | None, categories: Sequence[str], vocabulary: Mapping[str, str]) -> int:
    """The output channel a prompt names: a whole-word match of a category or a vocabulary entry
    (the longest first, so "office chair" beats "chair")."""
    text = " ".join(re.findall(r"[a-z0-9]+", (prompt or "").lower()))
    if not text:
        if len(categories) == 1:
            return 0
        raise UserError(f"the bundle's segmenter knows {', '.join(categories)}: name one with --prompt")
    names = {c: c for c in categories} | {k.lower(): v for k, v in vocabulary.items()}
    for phrase in sorted(names, key=len, reverse=True):
        if re.search(rf"(^| ){re.escape(phrase)}( |$)", text):
            return list(categories).index(names[phrase])
    raise UserError(f"the prompt '{prompt}' names none of the segmenter's categories ({', '.join(categories)}): "
                    "use one of them in the prompt, e.g. 'green chair', or train the segmenter on the new category")


class SegmenterStage:
    """uint8 views by name -> a boolean target mask per view (None where the target is not found)."""

    def __init__(self, session: ort.InferenceSession, info: Mapping, threshold: float = 0.5, min_pixels: int = 20) -> None:
        self.session = session
        self.categories = tuple(info["categories"])
        self.vocabulary = dict(info.get("vocabulary") or {})
        self.input_size = (int(info["input"]["height"]), int(info["input"]["width"]))
        self.input_name = session.get_inputs()[0].name
        # p > threshold  <=>  logit > log(threshold / (1 - threshold)): no sigmoid over the image.
        self.logit_threshold = math.log(threshold / (1 - threshold))
        self.min_pixels = min_pixels
        self.channel = 0

    def set_prompt(self, prompt: str | None) -> None:
        self.channel = prompt_category(prompt, self.categories, self.vocabulary)

    def logits(self, images: Mapping[str, np.ndarray], views: Sequence[str]) -> np.ndarray:
        """The prompt's channel for each view (V, h, w) at the graph's size."""
        batch = stack_views(images, views, self.input_size)
        return self.session.run(None, {self.input_name: batch})[0][:, self.channel]

    def masks(self, images: Mapping[str, np.ndarray], views: Sequence[str]) -> dict[str, np.ndarray | None]:
        logits = self.logits(images, views)
        return {view: self._mask(sized(logit, np.asarray(images[view]).shape[:2])) for view, logit in zip(views, logits)}

    def _mask(self, logit: np.ndarray) -> np.ndarray | None:
        mask = logit > self.logit_threshold
        return mask if int(mask.sum()) >= self.min_pixels else None

    def closer_look(self, images: Mapping[str, np.ndarray], views: Sequence[str], horizon_rows: Mapping[str, float],
                    zoom: int) -> dict[str, np.ndarray | None]:
        """Each view's masks from its horizon band magnified ``zoom`` times (``horizon_tiles``), all
        tiles in one session run: a chair two metres off is a few pixels tall at the graph's input
        size, where the segmenter misses it; magnified it is the size it learnt. Where tiles overlap,
        the larger logit counts; outside the band nothing is found."""
        tiles: dict[str, np.ndarray] = {}
        where: list[tuple[str, int, int, int, int]] = []
        canvases: dict[str, np.ndarray] = {}
        for view in views:
            image = np.asarray(images[view])
            canvases[view] = np.full(image.shape[:2], -np.inf, np.float32)
            for top, left, height, width in horizon_tiles(image.shape[0], image.shape[1], horizon_rows[view], zoom):
                tiles[f"{view}/{len(where)}"] = image[top:top + height, left:left + width]
                where.append((view, top, left, height, width))
        for (view, top, left, height, width), logit in zip(where, self.logits(tiles, list(tiles))):
            region = canvases[view][top:top + height, left:left + width]
            np.maximum(region, sized(logit, (height, width)), out=region)
        return {view: self._mask(canvas) for view, canvas in canvases.items()}


def sized(logit: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A logit map at the graph's output size -> at ``shape`` (height, width), bilinear."""
    if logit.shape == tuple(shape):
        return logit
    return cv2.resize(logit, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def horizon_tiles(height: int, width: int, horizon_row: float, zoom: int) -> list[tuple[int, int, int, int]]:
    """A closer look's tiles of a ``height`` x ``width`` view, each (top, left, height, width): a band
    of 1/``zoom`` of the view's height centred on the horizon (inside the image), cut into
    2 * ``zoom`` - 1 tiles of 1/``zoom`` of its width, overlapping by half, so an object on one
    tile's seam is whole in the tile across it."""
    tile_h, tile_w = max(1, round(height / zoom)), max(1, round(width / zoom))
    top = int(round(min(max(horizon_row - tile_h / 2, 0), height - tile_h)))
    count = 2 * zoom - 1
    lefts = np.linspace(0, width - tile_w, count).round().astype(int)
    return [(top, int(left), tile_h, tile_w) for left in lefts]
