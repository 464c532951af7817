"""Training features for ``gsam2-head``: SAM2 embeddings masked by recorded target masks.

The thesis trains its Grounded SAM2 head on features computed once from the recorded frames.
Here the masks come from the recording (``lm-collect --target-masks``: the renderer's
segmentation, an oracle) instead of detector + SAM2 decoder, so the head learns from exact
object masks; at run time the same head is fed by the bundle's detector and SAM2 (or, for
evaluation, by the same oracle). The features are built by the runtime's own
``runtime.grounded.features.object_features``, so training and deployment cannot drift apart.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

from policy.sam2 import Sam2EncoderGraph, sam2_input_size
from runtime.grounded.features import object_features


@torch.no_grad()
def grounded_features(sam2: nn.Module, images: np.ndarray, masks: np.ndarray, grid: tuple[int, int],
                      batch: int = 8, progress=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Views (N, V, H, W, 3) uint8 and target masks (N, V, H, W) bool -> tokens (N, 1, 256, gh, gw), boxes (N, 5)."""
    graph = Sam2EncoderGraph(sam2).eval()
    side = sam2_input_size(sam2)
    tokens, boxes = [], []
    for start in range(0, len(images), batch):
        chunk = images[start:start + batch]
        count, views = chunk.shape[:2]
        resized = np.stack([cv2.resize(v, (side, side), interpolation=cv2.INTER_LINEAR)
                            for v in chunk.reshape(-1, *chunk.shape[2:])])
        embeddings = graph(torch.from_numpy(resized))[2].numpy()
        embeddings = embeddings.reshape(count, views, *embeddings.shape[1:])
        for i in range(count):
            sample_masks = [m if m.any() else None for m in masks[start + i]]
            features = object_features(list(embeddings[i]), sample_masks, grid)
            tokens.append(features.tokens)
            boxes.append(features.box_vector[0])
        if progress:
            progress(min(start + batch, len(images)), len(images))
    return torch.from_numpy(np.stack(tokens)), torch.from_numpy(np.stack(boxes))
