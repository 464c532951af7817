"""OWLv2 (transformers ``Owlv2ForObjectDetection``): loading and its two export graphs.

OWLv2 scores every image patch against text queries embedded by a separate CLIP text tower, so
the two halves run at different rates on the robot: the text tower once per prompt
(``Owlv2TextGraph``), the image tower once per frame (``Owlv2ImageGraph``, which takes the
prompt's embedding as an input). Together they compute what the model's own ``forward`` does;
the tests check that.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from policy.local_models import from_local_dir

#: The CLIP statistics OWLv2's image processor normalises with.
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def load_owlv2(local_dir: str | Path | None = None, config=None) -> nn.Module:
    """The detector in eval mode from a local directory (``google/owlv2-base-patch16-ensemble``), or random."""
    from transformers import Owlv2Config, Owlv2ForObjectDetection

    if local_dir is not None:
        return from_local_dir(Owlv2ForObjectDetection, local_dir, "OWLv2", "google/owlv2-base-patch16-ensemble",
                              hint=" or pass the matching --detector").eval()
    return Owlv2ForObjectDetection(config or Owlv2Config()).eval()


def owlv2_input_size(model: nn.Module) -> int:
    """Side of the square image OWLv2 takes (960 for owlv2-base-patch16); its box bias is fixed to it."""
    return int(model.config.vision_config.image_size)


def owlv2_text_length(model: nn.Module) -> int:
    """Token positions of the text tower (16 for the released models)."""
    return int(model.config.text_config.max_position_embeddings)


class Owlv2TextGraph(nn.Module):
    """Tokenized queries (Q, L) and their attention mask -> text embeddings (Q, D), once per prompt."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, input_ids: torch.Tensor, attention_mask: torch.Tensor) -> torch.Tensor:
        return self.model.owlv2.get_text_features(input_ids=input_ids, attention_mask=attention_mask).pooler_output


class Owlv2ImageGraph(nn.Module):
    """uint8 square views (N, S, S, 3) and query embeddings (N, Q, D) -> logits (N, P, Q), boxes (N, P, 4).

    P = (S / patch)^2 patches, one candidate box each, (cx, cy, w, h) relative to the square
    image. The views arrive letterboxed to S x S (see ``runtime.grounded.owlv2.letterbox``).
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, views: torch.Tensor, query_embeds: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        images = (views.permute(0, 3, 1, 2).to(torch.float32) / 255.0 - self.mean) / self.std
        feature_map, _ = self.model.image_embedder(pixel_values=images)
        batch, rows, cols, width = feature_map.shape
        patches = feature_map.reshape(batch, rows * cols, width)
        logits, _ = self.model.class_predictor(patches, query_embeds, None)
        return logits, self.model.box_predictor(patches, feature_map)
