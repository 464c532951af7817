"""Imperfect masks on purpose: what a real segmenter does to the simulator's exact ones.

Each view's mask is, independently, eroded or dilated by up to ``max_morph_px`` pixels, dropped
(as if the target were not found in that view) with ``drop_view_p``, and given a false blob (a
filled ellipse elsewhere in the image, as a segmenter's false positive) with ``false_blob_p``.
``lm-train --recipe object-centric`` trains on such masks and ``lm-eval --mask-noise`` evaluates
on them (the mock applies them to the masks it publishes), so the figures do not rest on perfect
masks. The numbers live in ``configs/sim.yaml`` (``mask_noise:``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from configs.schema import In, checked


@dataclass(frozen=True)
@checked("mask_noise")
class MaskNoiseConfig:
    # lm-eval applies the noise only when this is true (--mask-noise sets it).
    enabled: bool = False
    # Each view's mask is eroded (negative) or dilated by up to this many pixels (uniform).
    max_morph_px: Annotated[int, In(ge=0, le=64, unit="px")] = 3
    # Chance that a view's mask is dropped entirely.
    drop_view_p: Annotated[float, In(ge=0, le=1)] = 0.1
    # Chance that a view gains a false blob, and the blob's largest radius in pixels.
    false_blob_p: Annotated[float, In(ge=0, le=1)] = 0.1
    false_blob_max_px: Annotated[int, In(ge=1, le=512, unit="px")] = 12
    # Seed of the noise (the mock and the recipe draw from it in order).
    seed: Annotated[int, In(ge=0, le=2**32 - 1)] = 0



def noisy_mask(mask: np.ndarray, config: MaskNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """One view's boolean mask with the configured noise drawn from ``rng``."""
    mask = np.asarray(mask, bool)
    if rng.random() < config.drop_view_p:
        return np.zeros_like(mask)
    out = mask.astype(np.uint8)
    k = int(rng.integers(-config.max_morph_px, config.max_morph_px + 1)) if config.max_morph_px else 0
    if k and out.any():
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(k) + 1, 2 * abs(k) + 1))
        out = cv2.dilate(out, kernel) if k > 0 else cv2.erode(out, kernel)
    if rng.random() < config.false_blob_p:
        height, width = mask.shape
        radius = (int(rng.integers(2, config.false_blob_max_px + 1)), int(rng.integers(2, config.false_blob_max_px + 1)))
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.ellipse(out, centre, radius, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return out.astype(bool)


def noisy_masks(masks: Mapping[str, np.ndarray], config: MaskNoiseConfig,
                rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {view: noisy_mask(mask, config, rng) for view, mask in masks.items()}
