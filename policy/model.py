"""The thesis' policy: shared encoder -> panoramic tokens -> cross-attention -> pooled MLP heads."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from policy.config import IMAGENET_MEAN, IMAGENET_STD, PolicyConfig
from policy.decoder import HEADS, NUM_CLASSES, action_decoder

def panorama_tokens(tokens: torch.Tensor) -> torch.Tensor:
    """(B, V, C, h, w) per-view feature maps -> (B, h * V * w, C) tokens of one panorama.

    The views are concatenated along width (front | left | right | back) before flattening.
    """
    batch, views, channels, height, width = tokens.shape
    panorama = tokens.permute(0, 2, 3, 1, 4).reshape(batch, channels, height, views * width)
    return panorama.flatten(2).transpose(1, 2)


def _view_major(tokens: torch.Tensor) -> torch.Tensor:
    """(B, V, C, h, w) per-view feature maps -> (B, V, h * w, C) tokens, view by view."""
    return tokens.flatten(3).transpose(2, 3)


def _head_dim(attention: nn.MultiheadAttention) -> int:
    return attention.embed_dim // attention.num_heads


def _heads(tokens: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, L, C) -> (B, H, L, C / H): the channels of each attention head."""
    return tokens.unflatten(-1, (heads, -1)).transpose(1, 2)


def _project(attention: nn.MultiheadAttention, tokens: torch.Tensor, which: int) -> torch.Tensor:
    """``attention``'s query (0), key (1) or value (2) projection of ``tokens`` (B, L, C)."""
    channels = attention.embed_dim
    rows = slice(which * channels, (which + 1) * channels)
    return F.linear(tokens, attention.in_proj_weight[rows], attention.in_proj_bias[rows])


class CrossAttention(nn.Module):
    """Current tokens query goal tokens (uni); with ``bi`` goal tokens also query current ones."""

    def __init__(self, channels: int, num_heads: int, bidirectional: bool) -> None:
        super().__init__()
        self.current_to_goal = nn.MultiheadAttention(channels, num_heads, batch_first=True)
        self.goal_to_current = nn.MultiheadAttention(channels, num_heads, batch_first=True) if bidirectional else None

    def forward(self, current: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        attended, _ = self.current_to_goal(current, goal, goal, need_weights=False)
        current_out = current + attended
        if self.goal_to_current is None:
            return current_out, goal
        attended_goal, _ = self.goal_to_current(goal, current, current, need_weights=False)
        return current_out, goal + attended_goal


class NavigationPolicy(nn.Module):
    """pi(current views, goal views) -> logits (B, 3, 3) over x, y, yaw x {negative, none, positive}.

    ``forward`` takes float views (B, V, 3, H, W) in [0, 1] and normalises them inside the model,
    as the authors' code does. The gsam2-head variant has no image encoder: its inputs are the
    masked SAM2 panoramas already pooled to a grid, (B, 1, 256, gh, gw).
    """

    def __init__(self, config: PolicyConfig, encoder: nn.Module | None) -> None:
        super().__init__()
        self.config = config
        self.encoder = encoder
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        # Per-channel statistics of the encoder's tokens, which the head standardises them with.
        # Identity unless lm-train measured them (see ``set_token_statistics``); they are part of
        # the state_dict, so the exported head carries them.
        self.register_buffer("token_mean", torch.zeros(config.channels))
        self.register_buffer("token_std", torch.ones(config.channels))
        self.attention = CrossAttention(config.channels, config.num_heads, config.attention == "bi")
        self.decoder = action_decoder(config.pooled_features, config.hidden_dim, config.decoder_layers)

    def set_token_statistics(self, tokens: torch.Tensor) -> None:
        """Measure per-channel mean and std over tokens (N, V, C, h, w) of training samples.

        A frozen random or pretrained encoder emits channels of very different scales; the head
        learns several times faster on standardised tokens (measured: python -m bench.head_training).
        Channels that hardly vary are divided by a tenth of the median std at most, not by their
        own: dividing by a tiny std would magnify rounding (ONNX against PyTorch) for no signal.
        """
        channels = tokens.transpose(0, 2).flatten(1).double()
        std = channels.std(1)
        self.token_mean.copy_(channels.mean(1).float())
        self.token_std.copy_(std.clamp_min(max(1e-3, 0.1 * float(std.median()))).float())

    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """Float images (N, 3, H, W) in [0, 1] -> feature maps (N, C, h, w)."""
        if self.encoder is None:
            raise TypeError("the gsam2-head policy takes SAM2 features, not images")
        return self.encoder((images - self.mean) / self.std)

    def encode(self, views: torch.Tensor) -> torch.Tensor:
        """Views (B, V, 3, H, W) -> tokens (B, V, C, h, w); gsam2-head features pass through."""
        if self.encoder is None:
            return views
        batch, num_views = views.shape[:2]
        features = self.encode_images(views.flatten(0, 1))
        return features.view(batch, num_views, *features.shape[1:])

    def head(self, current_tokens: torch.Tensor, goal_tokens: torch.Tensor,
             current_box: torch.Tensor | None = None, goal_box: torch.Tensor | None = None) -> torch.Tensor:
        """Tokens (B, V, C, h, w) of current and goal views (and gsam2 boxes (B, 5)) -> logits (B, 3, 3)."""
        current, goal = self.attention(panorama_tokens(self._standardise(current_tokens)),
                                       panorama_tokens(self._standardise(goal_tokens)))
        parts = [self._pool(current, current_tokens.shape), self._pool(goal, goal_tokens.shape)]
        if self.config.box_inputs:
            if current_box is None or goal_box is None:
                raise TypeError("this gsam2-head policy also takes the current and goal object boxes (B, 5)")
            parts += [current_box, goal_box]
        return self.decoder(torch.cat(parts, dim=-1)).view(-1, len(HEADS), NUM_CLASSES)

    def goal_state(self, goal_tokens: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The head's work that depends on the goal alone, done once per episode instead of every step.

        Goal tokens (B, V, C, h, w) -> (keys, values, decoder term[, goal queries]), laid out for
        ``head_from_goal_state``: the current-to-goal attention's keys per head, transposed and
        scaled by 1/sqrt(head dim), (B, 1, H, d, L), and values (B, 1, H, L, d) (the 1 broadcasts
        over the current views); the goal's share of the first decoder layer (its pooled tokens
        through that layer's goal columns, plus the bias); with bi attention the goal-to-current
        queries per view, scaled, (B, V, H, h * w, d). Together with ``head_from_goal_state`` they
        equal ``head``: the attention and the pooling are linear where they are split.
        """
        if self.config.box_inputs:
            raise TypeError("a gsam2 head with object boxes keeps the two-input head")
        goal = self._standardise(goal_tokens)
        tokens = _view_major(goal)  # (B, V, hw, C); the key order is the softmax's to ignore
        to_goal = self.attention.current_to_goal
        scale = _head_dim(to_goal) ** -0.5
        first, half = self.decoder[0], self.decoder[0].in_features // 2
        term = F.linear(self._pool(panorama_tokens(goal), goal_tokens.shape), first.weight[:, half:], first.bias)
        keys = _heads(_project(to_goal, tokens.flatten(1, 2), 1), to_goal.num_heads)  # (B, H, L, d)
        values = _heads(_project(to_goal, tokens.flatten(1, 2), 2), to_goal.num_heads)
        state = ((keys.transpose(2, 3) * scale).unsqueeze(1), values.unsqueeze(1), term)
        back = self.attention.goal_to_current
        if back is not None:
            queries = _project(back, tokens, 0)  # (B, V, hw, C)
            state += (queries.unflatten(-1, (back.num_heads, -1)).transpose(2, 3) * scale,)
        return state

    def head_from_goal_state(self, current_tokens: torch.Tensor, *state: torch.Tensor) -> torch.Tensor:
        """Current tokens (B, V, C, h, w) and ``goal_state`` -> logits (B, 3, 3), as ``head`` gives them.

        Pooling is a mean, so it is taken as early as it can be: the decoder reads the pooled
        attention output, which is the output projection of the attention weights pooled over the
        queries, times the values. Each step thus projects only the pooled rows (V or 1 of them,
        not h * V * w), and the token standardisation is folded into the query projection.
        """
        keys, values, term = state[:3]
        maps = current_tokens.flatten(3)  # (B, V, C, hw), not standardised
        to_goal = self.attention.current_to_goal
        heads = to_goal.num_heads
        channels = to_goal.embed_dim
        weight, bias = to_goal.in_proj_weight[:channels], to_goal.in_proj_bias[:channels]
        folded = weight / self.token_std  # the query projection of standardised tokens
        queries = (folded @ maps + (bias - folded @ self.token_mean).unsqueeze(-1))  # (B, V, C, hw)
        queries = queries.unflatten(2, (heads, -1)).transpose(3, 4)  # (B, V, H, hw, d)
        attended = self._pooled_attention(to_goal, queries @ keys, values)
        pooled = (maps.mean(3) - self.token_mean) / self.token_std  # (B, V, C): each view's mean token
        if self.config.pooling == "panorama":
            pooled = pooled.mean(1, keepdim=True)
        first, half = self.decoder[0], self.decoder[0].in_features // 2
        hidden = F.linear((pooled + attended).flatten(1), first.weight[:, :half]) + term
        back = self.attention.goal_to_current
        if back is not None:  # the goal's residual is in ``term``; its attended update depends on this step
            standardised = ((_view_major(current_tokens) - self.token_mean) / self.token_std).flatten(1, 2)
            current_keys = _heads(_project(back, standardised, 1), heads).transpose(2, 3).unsqueeze(1)
            current_values = _heads(_project(back, standardised, 2), heads).unsqueeze(1)
            update = self._pooled_attention(back, state[3] @ current_keys, current_values)
            hidden = hidden + F.linear(update.flatten(1), first.weight[:, half:])
        return self.decoder[1:](hidden).view(-1, len(HEADS), NUM_CLASSES)

    def _pooled_attention(self, attention: nn.MultiheadAttention, scores: torch.Tensor,
                          values: torch.Tensor) -> torch.Tensor:
        """Scaled scores (B, V, H, hw, L) and values (B, 1, H, L, d) -> the attention output pooled
        as ``_pool`` pools tokens: (B, V, C) per view, (B, 1, C) over the panorama."""
        weights = scores.softmax(-1)
        dims = (1, 3) if self.config.pooling == "panorama" else (3,)
        mixed = weights.mean(dims, keepdim=True) @ values  # (B, V or 1, H, 1, d)
        return attention.out_proj(mixed.flatten(2))

    def _standardise(self, tokens: torch.Tensor) -> torch.Tensor:
        return (tokens - self.token_mean.view(1, 1, -1, 1, 1)) / self.token_std.view(1, 1, -1, 1, 1)

    def _pool(self, tokens: torch.Tensor, shape: torch.Size) -> torch.Tensor:
        """Panorama tokens (B, h * V * w, C) -> (B, C), or (B, V * C) with per-view pooling."""
        if self.config.pooling == "panorama":
            return tokens.mean(dim=1)
        batch, views, channels, height, width = shape
        per_view = tokens.reshape(batch, height, views, width, channels).mean(dim=(1, 3))
        return per_view.flatten(1)

    def forward(self, current_views: torch.Tensor, goal_views: torch.Tensor,
                current_box: torch.Tensor | None = None, goal_box: torch.Tensor | None = None) -> torch.Tensor:
        return self.head(self.encode(current_views), self.encode(goal_views), current_box, goal_box)


def build_policy(
    config: PolicyConfig | None = None,
    resnet_weights: str | Path | None = None,
    dinov2_dir: str | Path | None = None,
) -> NavigationPolicy:
    """Build the policy; encoder weights come from local files only, or are random.

    Args:
        config: the architecture (defaults: ResNet18, uni attention, 224x224).
        resnet_weights: a torchvision ``resnet18`` weight file such as ``resnet18-f37072fd.pth``.
        dinov2_dir: a local Hugging Face directory of ``facebook/dinov2-small``.
    """
    config = config or PolicyConfig()
    encoder: nn.Module | None
    if config.encoder == "resnet18":
        from policy.resnet import ResNet18Trunk, load_torchvision_resnet18

        encoder = load_torchvision_resnet18(resnet_weights) if resnet_weights else ResNet18Trunk()
    elif config.encoder == "dinov2-s":
        from policy.dinov2 import Dinov2Encoder

        encoder = Dinov2Encoder(config, pretrained_dir=dinov2_dir)
    elif config.encoder == "geometry":
        from policy.geometry_head import GeometryHead

        return GeometryHead(config)  # type: ignore[return-value]
    else:
        encoder = None
    return NavigationPolicy(config, encoder)
