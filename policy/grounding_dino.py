"""Grounding DINO (transformers ``GroundingDinoForObjectDetection``): loading and its export form.

The text-mask helper transformers uses (``generate_masks_with_special_tokens_and_transfer_map``)
needs ``cummax``/``cummin``/``isin``, which the ONNX exporter does not take. ``exportable_text_masks``
computes the same masks from pairwise index comparisons; ``exportable_grounding_dino`` swaps it
in while a graph is traced. The tests check both against each other on prompts shaped like the
real ones ("green chair .", "a chair . a table .", padded).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import nn

from policy.config import IMAGENET_MEAN, IMAGENET_STD
from policy.local_models import from_local_dir


def load_grounding_dino(local_dir: str | Path | None = None, config=None) -> nn.Module:
    """The detector in eval mode from a local directory (``IDEA-Research/grounding-dino-tiny``), or random."""
    from transformers import GroundingDinoConfig, GroundingDinoForObjectDetection

    if local_dir is not None:
        return from_local_dir(GroundingDinoForObjectDetection, local_dir, "Grounding DINO", "IDEA-Research/grounding-dino-tiny",
                              hint=" or pass the matching --detector").eval()
    return GroundingDinoForObjectDetection(config or GroundingDinoConfig()).eval()


def exportable_text_masks(input_ids: torch.Tensor, special_tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """transformers' phrase masks and position ids, without cummax, cummin or isin.

    Tokens between two delimiters (``[CLS]``, ``[SEP]``, ``.``, ``?``) attend to each other;
    position ids restart after each delimiter.
    """
    batch, length = input_ids.shape
    special = (input_ids.unsqueeze(-1) == special_tokens.view(1, 1, -1)).any(-1).unsqueeze(1)  # (B, 1, j)
    index = torch.arange(length, device=input_ids.device)
    earlier = (index.view(1, length) < index.view(length, 1)).unsqueeze(0)  # [i, j]: j < i
    later = (index.view(1, length) >= index.view(length, 1)).unsqueeze(0)  # [i, j]: j >= i
    none_before = torch.full((), -1, dtype=index.dtype, device=index.device)
    none_after = torch.full((), length, dtype=index.dtype, device=index.device)
    previous = torch.where(earlier & special, index.view(1, 1, length), none_before).amax(-1)
    following = torch.where(later & special, index.view(1, 1, length), none_after).amin(-1)
    valid = (following != 0) & (following != length - 1) & (following != length)
    mask = (following.unsqueeze(2) == following.unsqueeze(1)) & valid.unsqueeze(1)
    mask = mask | torch.eye(length, dtype=torch.bool, device=input_ids.device).unsqueeze(0)
    positions = torch.where(valid, index.view(1, length) - previous - 1, torch.zeros_like(previous))
    return mask, positions.clamp(min=0).long()


@contextlib.contextmanager
def exportable_grounding_dino() -> Iterator[None]:
    """Trace Grounding DINO with ``exportable_text_masks`` in place of transformers' helper."""
    from transformers.models.grounding_dino import modeling_grounding_dino as module

    original = module.generate_masks_with_special_tokens_and_transfer_map
    module.generate_masks_with_special_tokens_and_transfer_map = exportable_text_masks
    try:
        yield
    finally:
        module.generate_masks_with_special_tokens_and_transfer_map = original


class GroundingDinoGraph(nn.Module):
    """uint8 views (N, H, W, 3) and a tokenized prompt (N, L) -> logits (N, Q, max_text_len), boxes (N, Q, 4).

    Boxes are (cx, cy, w, h) relative to the image; logits at padded text positions are -inf.
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, views: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        images = (views.permute(0, 3, 1, 2).to(torch.float32) / 255.0 - self.mean) / self.std
        out = self.model(pixel_values=images, input_ids=input_ids, attention_mask=attention_mask,
                         token_type_ids=torch.zeros_like(input_ids))
        return out.logits, out.pred_boxes
