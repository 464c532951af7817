"""SAM2 on onnxruntime: image embeddings per view, and the mask of a chosen box.

The two graphs come from ``lm-export`` (``export/sam2.py``). Views of any size are resized to
SAM2's square input; boxes are given and masks returned in the view's own pixels, so the rest
of the pipeline never sees SAM2's input frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import onnxruntime as ort

from runtime.grounded.features import ObjectFeatures, object_features

FEATURE_NAMES = ("feat_s0", "feat_s1", "embeddings")


@dataclass
class Sam2Frame:
    """The encoder's outputs for a set of views, and each view's (height, width)."""

    feat_s0: np.ndarray
    feat_s1: np.ndarray
    embeddings: np.ndarray
    view_sizes: list[tuple[int, int]]


class Sam2Runner:
    def __init__(self, encoder: ort.InferenceSession, decoder: ort.InferenceSession) -> None:
        self.encoder, self.decoder = encoder, decoder
        self.side = int(encoder.get_inputs()[0].shape[1])

    def embed(self, views: Sequence[np.ndarray]) -> Sam2Frame:
        """uint8 RGB views (H, W, 3), any size -> the encoder's outputs, one row per view."""
        batch = np.stack([cv2.resize(v, (self.side, self.side), interpolation=cv2.INTER_LINEAR) for v in views])
        feat_s0, feat_s1, embeddings = self.encoder.run(list(FEATURE_NAMES), {"views": batch})
        return Sam2Frame(feat_s0, feat_s1, embeddings, [v.shape[:2] for v in views])

    def segment(self, frame: Sam2Frame, index: int, box: Sequence[float]) -> tuple[np.ndarray, float]:
        """Boolean mask (H, W) of view ``index`` for ``box`` (x0, y0, x1, y1) in its pixels, and SAM2's IoU score."""
        height, width = frame.view_sizes[index]
        scale = np.array([self.side / width, self.side / height] * 2, np.float32)
        boxes = (np.asarray(box, np.float32) * scale).reshape(1, 1, 4)
        rows = slice(index, index + 1)
        logits, score = self.decoder.run(
            ["mask_logits", "iou"],
            {"feat_s0": frame.feat_s0[rows], "feat_s1": frame.feat_s1[rows], "embeddings": frame.embeddings[rows],
             "boxes": boxes},
        )
        mask = cv2.resize(logits[0], (width, height), interpolation=cv2.INTER_LINEAR) > 0
        return mask, float(score[0])

    def object_features(self, frame: Sam2Frame, boxes: Sequence[Sequence[float] | None],
                        grid: tuple[int, int]) -> tuple[ObjectFeatures, list[np.ndarray | None]]:
        """Masks for each view's box (None: not found there) and the head's object-centric tokens."""
        masks = [None if box is None else self.segment(frame, i, box)[0] for i, box in enumerate(boxes)]
        return object_features(list(frame.embeddings), masks, grid), masks
