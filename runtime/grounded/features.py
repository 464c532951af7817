"""Grounded SAM2's glue, torch-free: which box to follow, and the object-centric features.

The detector proposes boxes for the prompt, SAM2 turns the chosen box into a mask, and the
head sees the SAM2 embeddings of the masked object only. This module holds the numpy parts
between the graphs, shared by the runtime and by ``lm-train`` (which builds the training
features with the same code, so training and deployment cannot drift apart):

- ``merge_overlapping`` and ``choose_box``: overlapping detections merged keeping the largest;
  then the detection with the highest IoU to the previous step's box, or the highest score;
- ``object_features``: the views' embeddings side by side as a panorama, the mask resized to
  that grid, the mask's bounding region cropped and multiplied by the mask, adaptive average
  pooling to a fixed grid; an empty mask gives zeros and ``found=False``;
- ``goal_reached``: the authors' stop test, IoU(goal box, box) and the mask centres' x offset.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Detection:
    """One box (x0, y0, x1, y1) in pixels of the view it was found in, with its score."""

    box: tuple[float, float, float, float]
    score: float
    view: str = "front"

    @property
    def area(self) -> float:
        x0, y0, x1, y1 = self.box
        return max(0.0, x1 - x0) * max(0.0, y1 - y0)


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two (x0, y0, x1, y1) boxes; 0 for empty ones."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two boolean masks; two empty masks agree (1.0)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def merge_overlapping(detections: Sequence[Detection], threshold: float) -> list[Detection]:
    """Of detections in the same view overlapping by IoU > ``threshold``, keep the largest box.

    The kept box takes the group's best score, so merging never lowers a detection's rank.
    """
    kept: list[Detection] = []
    for det in sorted(detections, key=lambda d: d.area, reverse=True):
        for index, big in enumerate(kept):
            if big.view == det.view and iou(big.box, det.box) > threshold:
                kept[index] = Detection(big.box, max(big.score, det.score), big.view)
                break
        else:
            kept.append(det)
    return kept


def mask_detection(mask: np.ndarray, view: str) -> Detection | None:
    """The bounding box of a boolean mask as a detection (score 1), or None for an empty mask."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if rows.size == 0:
        return None
    return Detection((float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)), 1.0, view)


def choose_box(detections: Sequence[Detection], previous: Detection | None) -> Detection | None:
    """The detection to follow this step: best IoU with ``previous`` in its view, else best score.

    Following the previous box keeps the policy on one object when the prompt matches two.
    """
    if not detections:
        return None
    if previous is not None:
        overlaps = [(iou(d.box, previous.box), d.score, i) for i, d in enumerate(detections) if d.view == previous.view]
        if overlaps and max(overlaps)[0] > 0:
            return detections[max(overlaps)[2]]
    return max(detections, key=lambda d: d.score)


@dataclass(frozen=True)
class ObjectFeatures:
    """The head's input (1, C, gh, gw) for one step, the mask's box on the grid, and whether it exists.

    ``box`` is (x0, y0, x1, y1) on the panorama grid normalised to [0, 1]: the position of the
    object, which the crop itself no longer carries.
    """

    tokens: np.ndarray
    box: tuple[float, float, float, float]
    found: bool

    @property
    def box_vector(self) -> np.ndarray:
        """(1, 5) float32: the box and the found flag, as a gsam2 head with box inputs takes them."""
        return np.array([[*self.box, float(self.found)]], np.float32)


def adaptive_avg_pool2d(array: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(C, H, W) -> (C, oh, ow) with PyTorch's adaptive average pooling bins (start floor, end ceil)."""
    channels, height, width = array.shape
    out_h, out_w = size
    integral = np.zeros((channels, height + 1, width + 1), np.float64)
    integral[:, 1:, 1:] = array.astype(np.float64).cumsum(1).cumsum(2)
    rows = [(i * height // out_h, -(-(i + 1) * height // out_h)) for i in range(out_h)]
    cols = [(j * width // out_w, -(-(j + 1) * width // out_w)) for j in range(out_w)]
    out = np.empty((channels, out_h, out_w), np.float64)
    for i, (r0, r1) in enumerate(rows):
        for j, (c0, c1) in enumerate(cols):
            total = integral[:, r1, c1] - integral[:, r0, c1] - integral[:, r1, c0] + integral[:, r0, c0]
            out[:, i, j] = total / ((r1 - r0) * (c1 - c0))
    return out.astype(np.float32)


def panorama(per_view: Sequence[np.ndarray]) -> np.ndarray:
    """Views' arrays (C, h, w) or masks (h, w) side by side along width, in the given order."""
    return np.concatenate(list(per_view), axis=-1)


def object_features(embeddings: Sequence[np.ndarray], masks: Sequence[np.ndarray | None],
                    grid: tuple[int, int] = (16, 16)) -> ObjectFeatures:
    """Object-centric tokens from each view's SAM2 embedding (C, h, w) and mask (H, W) or None.

    A view without a mask contributes zeros to the panorama mask. The panorama mask is resized
    (nearest) to the embedding grid, its bounding region cropped from the embeddings and the
    mask, multiplied, and pooled to ``grid``.
    """
    features = panorama(embeddings)
    channels, height, width = features.shape
    view_h, view_w = embeddings[0].shape[1:]
    resized = []
    for mask in masks:
        if mask is None:
            resized.append(np.zeros((view_h, view_w), np.float32))
        else:
            binary = (np.asarray(mask) > 0).astype(np.uint8)
            resized.append(cv2.resize(binary, (view_w, view_h), interpolation=cv2.INTER_NEAREST).astype(np.float32))
    grid_mask = panorama(resized)
    rows, cols = np.flatnonzero(grid_mask.any(1)), np.flatnonzero(grid_mask.any(0))
    if rows.size == 0:
        return ObjectFeatures(np.zeros((1, channels, *grid), np.float32), (0.0, 0.0, 0.0, 0.0), False)
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    crop = features[:, r0:r1, c0:c1] * grid_mask[None, r0:r1, c0:c1]
    box = (c0 / width, r0 / height, c1 / width, r1 / height)
    return ObjectFeatures(adaptive_avg_pool2d(crop, grid)[None], box, True)


def mask_centre_x(mask: np.ndarray) -> float | None:
    """x of the mask's centre of mass in pixels, or None for an empty mask."""
    cols = np.flatnonzero(np.asarray(mask) > 0) % np.asarray(mask).shape[1]
    return float(cols.mean()) if cols.size else None


def goal_reached(goal_box: Sequence[float], box: Sequence[float], goal_mask: np.ndarray, mask: np.ndarray,
                 min_iou: float, max_centre_dx_px: float) -> bool:
    """The authors' stop test: IoU(goal box, box) > ``min_iou`` and the mask centres' x within ``max_centre_dx_px``."""
    goal_x, x = mask_centre_x(goal_mask), mask_centre_x(mask)
    if goal_x is None or x is None:
        return False
    return iou(goal_box, box) > min_iou and abs(goal_x - x) < max_centre_dx_px
