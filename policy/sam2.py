"""SAM2 (transformers ``Sam2Model``) for the Grounded SAM2 encoder: loading and its two stages.

Weights come from a local Hugging Face directory only (``facebook/sam2.1-hiera-tiny`` saved
with ``save_pretrained``), or from a ``Sam2Config`` with random weights for tests. The model is
split the way the runtime calls it: the image encoder once per view and frame, and the prompt
encoder + mask decoder once per chosen box.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from policy.config import IMAGENET_MEAN, IMAGENET_STD
from policy.local_models import from_local_dir


def load_sam2(local_dir: str | Path | None = None, config=None) -> nn.Module:
    """``Sam2Model`` in eval mode from ``local_dir``, or randomly initialised from ``config``."""
    from transformers import Sam2Config, Sam2Model

    if local_dir is not None:
        return from_local_dir(Sam2Model, local_dir, "SAM2", "facebook/sam2.1-hiera-tiny").eval()
    return Sam2Model(config or Sam2Config()).eval()


def sam2_input_size(model: nn.Module) -> int:
    """Side of the square image SAM2 takes (1024 for the released models)."""
    return int(model.config.vision_config.backbone_config.image_size[0])


class Sam2EncoderGraph(nn.Module):
    """uint8 RGB views (N, S, S, 3) -> (high-res features s0, s1, image embeddings (N, 256, S/16, S/16))."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, views: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        images = (views.permute(0, 3, 1, 2).to(torch.float32) / 255.0 - self.mean) / self.std
        feat_s0, feat_s1, embeddings = self.model.get_image_embeddings(images)
        return feat_s0, feat_s1, embeddings


class Sam2DecoderGraph(nn.Module):
    """Encoder outputs and one box (N, 1, 4) in input pixels -> mask logits (N, S/4, S/4), IoU score (N,)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, feat_s0: torch.Tensor, feat_s1: torch.Tensor, embeddings: torch.Tensor,
                boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.model(image_embeddings=[feat_s0, feat_s1, embeddings], input_boxes=boxes, multimask_output=False)
        return out.pred_masks[:, 0, 0], out.iou_scores[:, 0, 0]
