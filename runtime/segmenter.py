"""The geometry bundle's own mask stage on the robot: ``segmenter.onnx`` on onnxruntime, no torch.

Four camera views go through the category segmenter in one session run (a batch of four at the
graph's input size, resized as the encoders' inputs are); the prompt's category channel is
thresholded (``grounding.segmenter_threshold`` on its probability) and each mask is resized back
to its view's size, so the geometry features see the masks at the resolution the simulator's
segmentation has. Masks smaller than ``grounding.segmenter_min_pixels`` count as not found.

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
        out: dict[str, np.ndarray | None] = {}
        for view, logit in zip(views, logits):
            height, width = np.asarray(images[view]).shape[:2]
            if (height, width) != logit.shape:
                logit = cv2.resize(logit, (width, height), interpolation=cv2.INTER_LINEAR)
            mask = logit > self.logit_threshold
            out[view] = mask if int(mask.sum()) >= self.min_pixels else None
        return out
