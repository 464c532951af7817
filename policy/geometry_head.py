"""The object-geometry policy's head: current, goal and current-minus-goal features -> three heads.

There is no image encoder and no attention: the features (``runtime.geometry``) already say where
the target is in the robot's frame, so the thesis' MLP (``hidden_dim`` units, ``decoder_layers``
layers) sees both sides and their difference. The features are standardised inside the head with
statistics measured on the training set, so the exported graph takes the runtime's features as
they are.
"""

from __future__ import annotations

import torch
from torch import nn

from policy.config import PolicyConfig
from policy.decoder import HEADS, NUM_CLASSES, action_decoder


class GeometryHead(nn.Module):
    """pi(current features (B, F), goal features (B, F)) -> logits (B, 3, 3)."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = None  # no image encoder: the checkpoint loader and exporter ask
        size = config.geometry.size
        self.register_buffer("feature_mean", torch.zeros(size))
        self.register_buffer("feature_std", torch.ones(size))
        self.decoder = action_decoder(3 * size, config.hidden_dim, config.decoder_layers)

    def set_feature_statistics(self, features: torch.Tensor) -> None:
        """Per-feature mean and std over training features (N, F); near-constant features (flags
        that hardly change, empty bins) are divided by 0.05 at most, not by their tiny std."""
        features = features.double()
        self.feature_mean.copy_(features.mean(0).float())
        self.feature_std.copy_(features.std(0).clamp_min(0.05).float())

    def head(self, current: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        current = (current - self.feature_mean) / self.feature_std
        goal = (goal - self.feature_mean) / self.feature_std
        return self.decoder(torch.cat([current, goal, current - goal], dim=-1)).view(-1, len(HEADS), NUM_CLASSES)

    def forward(self, current_features: torch.Tensor, goal_features: torch.Tensor) -> torch.Tensor:
        return self.head(current_features, goal_features)
