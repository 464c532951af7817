"""Frozen DINOv2 ViT-S/14 encoder (transformers' ``Dinov2Model``): images -> 384-d patch tokens."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import nn

from policy.config import DINOV2_PATCH, ENCODER_CHANNELS, PolicyConfig
from configs.errors import UserError


def tiny_or_full_config(layers: int):
    """The ViT-S/14 architecture (hidden 384, 6 heads, patch 14) with ``layers`` blocks."""
    from transformers import Dinov2Config

    return Dinov2Config(
        hidden_size=384,
        num_hidden_layers=layers,
        num_attention_heads=6,
        intermediate_size=4 * 384,
        patch_size=DINOV2_PATCH,
        image_size=518,
    )


class Dinov2Encoder(nn.Module):
    """Patch tokens of a frozen DINOv2 as a feature map (N, 384, H/14, W/14).

    The CLS token is dropped; the weights never train (the thesis keeps DINOv2 frozen), and the
    module stays in eval mode even when the policy around it trains.
    """

    def __init__(self, config: PolicyConfig, pretrained_dir: str | Path | None = None) -> None:
        super().__init__()
        from transformers import Dinov2Model

        if pretrained_dir is not None:
            self.model = load_pretrained_dinov2(pretrained_dir, config)
        else:
            self.model = Dinov2Model(tiny_or_full_config(config.dinov2_layers))
        self.model.eval()
        for param in self.model.parameters():
            param.requires_grad_(False)

    def train(self, mode: bool = True) -> "Dinov2Encoder":
        super().train(mode)
        self.model.eval()
        return self

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        height, width = pixels.shape[-2:]
        tokens = self.model(pixel_values=pixels).last_hidden_state[:, 1:, :]
        grid_h, grid_w = height // DINOV2_PATCH, width // DINOV2_PATCH
        return tokens.transpose(1, 2).reshape(pixels.shape[0], tokens.shape[-1], grid_h, grid_w)


def load_pretrained_dinov2(directory: str | Path, config: PolicyConfig):
    """``Dinov2Model.from_pretrained`` from a local directory only (nothing is downloaded)."""
    from transformers import Dinov2Model

    from policy.local_models import from_local_dir

    directory = Path(directory)
    model = from_local_dir(Dinov2Model, directory, "DINOv2", "facebook/dinov2-small")
    hf = model.config
    if hf.hidden_size != ENCODER_CHANNELS["dinov2-s"] or hf.patch_size != DINOV2_PATCH:
        raise UserError(
            f"{directory} holds a DINOv2 with hidden size {hf.hidden_size} and patch {hf.patch_size}: "
            "dinov2-s needs ViT-S/14 (hidden 384, patch 14)"
        )
    if hf.num_hidden_layers != config.dinov2_layers:
        raise UserError(
            f"{directory} has {hf.num_hidden_layers} layers but the policy config says dinov2_layers="
            f"{config.dinov2_layers}: make them agree"
        )
    return model


@contextlib.contextmanager
def fixed_position_embeddings(encoder: Dinov2Encoder, height: int, width: int) -> Iterator[None]:
    """Replace the bicubic position-embedding interpolation by its result for one input size.

    Exported graphs then carry a constant instead of a Resize whose parity differs between
    exporters and runtimes; the eager model is unchanged outside the ``with`` block.
    """
    embeddings = encoder.model.embeddings
    with torch.no_grad():
        dummy = torch.zeros(1, (height // DINOV2_PATCH) * (width // DINOV2_PATCH) + 1, embeddings.config.hidden_size)
        table = embeddings.interpolate_pos_encoding(dummy, height, width).detach().clone()
    original = embeddings.interpolate_pos_encoding
    embeddings.interpolate_pos_encoding = lambda _emb, _h, _w: table  # type: ignore[method-assign]
    try:
        yield
    finally:
        embeddings.interpolate_pos_encoding = original  # type: ignore[method-assign]
