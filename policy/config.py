"""The policy's architecture as one dataclass, saved inside every checkpoint and bundle."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from configs.loader import build_dataclass, to_dict
from drivers.base import VIEWS
from runtime.geometry import GeometrySpec
from configs.errors import UserError

ENCODERS = ("resnet18", "dinov2-s", "gsam2-head", "geometry")
ATTENTIONS = ("uni", "bi")
POOLINGS = ("panorama", "view")
DETECTORS = ("grounding-dino", "owlv2")
#: An object box as the gsam2 head takes it: x0, y0, x1, y1 on the panorama grid in [0, 1], found.
BOX_FEATURES = 5

#: Channels of each encoder's tokens.
ENCODER_CHANNELS = {"resnet18": 512, "dinov2-s": 384, "gsam2-head": 256, "geometry": 0}
#: ImageNet statistics, which both ResNet18 and DINOv2 were trained with.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DINOV2_PATCH = 14


@dataclass(frozen=True)
class PolicyConfig:
    """Architecture of pi(current views, goal views) -> logits (B, 3, 3).

    The defaults are the thesis' ResNet18 with unidirectional cross-attention at 224x224.
    """

    # Vision encoder shared by all views: resnet18, dinov2-s, or gsam2-head (the second stage of
    # Grounded SAM2, fed with masked SAM2 features already pooled to a grid).
    # geometry: the object-geometry features of the target's masks (runtime/geometry.py), no
    # image encoder and no attention: current, goal and their difference into the MLP.
    encoder: Literal["resnet18", "dinov2-s", "gsam2-head", "geometry"] = "resnet18"
    # Cross-attention: "uni" (current queries goal) or "bi" (also goal queries current).
    attention: Literal["uni", "bi"] = "uni"
    # Global average pooling after the attention: over the whole panorama (the thesis), or per
    # view with the views' means concatenated ("view"), which keeps which camera saw what.
    pooling: Literal["panorama", "view"] = "panorama"
    # Input image size (height, width) of every view, in pixels.
    image_size: tuple[int, int] = (224, 224)
    # Camera views in the order they are stacked, concatenated along width into one panorama.
    views: tuple[str, ...] = VIEWS
    # Heads of torch.nn.MultiheadAttention.
    num_heads: int = 8
    # Hidden units of the decoder MLP.
    hidden_dim: int = 1024
    # Linear layers of the decoder MLP (ReLU between them).
    decoder_layers: int = 5
    # Transformer layers of DINOv2 (12 for ViT-S/14; fewer only for tiny test models).
    dinov2_layers: int = 12
    # gsam2-head: the grid (height, width) the masked SAM2 panorama is pooled to.
    gsam2_grid: tuple[int, int] = (16, 16)
    # gsam2-head: the head also takes each side's object box on the panorama grid and a found
    # flag (x0, y0, x1, y1, found), as the authors' features carry it: the crop alone loses where
    # the object is.
    object_box: bool = True
    # gsam2-head: the text-prompted detector whose boxes SAM2 segments (lm-export --detector).
    detector: Literal["grounding-dino", "owlv2"] = "grounding-dino"
    # geometry: the camera rig and feature layout (stored in the checkpoint and the manifest).
    geometry: GeometrySpec | None = None

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise UserError(f"unknown encoder {self.encoder!r}: choose one of {', '.join(ENCODERS)}")
        if self.attention not in ATTENTIONS:
            raise UserError(f"unknown attention {self.attention!r}: choose uni or bi")
        if self.pooling not in POOLINGS:
            raise UserError(f"unknown pooling {self.pooling!r}: choose panorama or view")
        height, width = self.image_size
        if height <= 0 or width <= 0:
            raise UserError(f"image size {height}x{width} must be positive")
        if self.encoder == "resnet18" and (height < 32 or width < 32):
            raise UserError(f"image size {height}x{width} is too small for resnet18: use at least 32x32")
        if self.encoder == "dinov2-s" and (height % DINOV2_PATCH or width % DINOV2_PATCH):
            raise UserError(
                f"image size {height}x{width} is not a multiple of 14, which dinov2-s needs: "
                f"use e.g. {_round14(height)}x{_round14(width)}"
            )
        if self.channels % self.num_heads:
            raise UserError(f"{self.channels} channels cannot be split into {self.num_heads} attention heads")
        if self.decoder_layers < 1 or self.hidden_dim < 1:
            raise UserError("decoder_layers and hidden_dim must be positive")
        if self.detector not in DETECTORS:
            raise UserError(f"unknown detector {self.detector!r}: choose one of {', '.join(DETECTORS)}")
        if any(g <= 0 for g in self.gsam2_grid):
            raise UserError("gsam2_grid must be positive")
        if len(set(self.views)) != len(self.views) or not self.views:
            raise UserError(f"views {self.views} must be a non-empty list of distinct names")
        if self.encoder == "geometry":
            if self.geometry is None:
                raise UserError("a geometry policy needs its camera rig (config.geometry): lm-train --recipe "
                                "object-centric writes one")
            if self.geometry.views != tuple(self.views):
                raise UserError(f"geometry cameras {self.geometry.views} do not match the views {self.views}")

    @property
    def channels(self) -> int:
        """Channels C of the tokens the encoder produces."""
        return ENCODER_CHANNELS[self.encoder]

    @property
    def feature_grid(self) -> tuple[int, int]:
        """Spatial size (h, w) of one view's feature map (or of the gsam2 panorama grid)."""
        height, width = self.image_size
        if self.encoder == "resnet18":
            return _resnet_out(height), _resnet_out(width)
        if self.encoder == "dinov2-s":
            return height // DINOV2_PATCH, width // DINOV2_PATCH
        return self.gsam2_grid

    @property
    def token_views(self) -> int:
        """Views in the head's token input: one per camera, or 1 for the gsam2 panorama."""
        return 1 if self.encoder == "gsam2-head" else len(self.views)

    @property
    def token_shape(self) -> tuple[int, ...]:
        """Shape (V, C, h, w) of one sample's tokens as the head takes them; (F,) for geometry."""
        if self.encoder == "geometry":
            return (self.geometry.size,)
        h, w = self.feature_grid
        return (self.token_views, self.channels, h, w)

    @property
    def box_inputs(self) -> bool:
        """Whether the head takes the object boxes (gsam2-head with ``object_box``)."""
        return self.encoder == "gsam2-head" and self.object_box

    @property
    def pooled_features(self) -> int:
        """Width of the decoder's input: current and goal pooled tokens (and boxes), concatenated."""
        pooled = 2 * self.channels * (self.token_views if self.pooling == "view" else 1)
        return pooled + (2 * BOX_FEATURES if self.box_inputs else 0)

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "PolicyConfig":
        return build_dataclass(cls, data, "config")


def _round14(side: int) -> int:
    return max(DINOV2_PATCH, round(side / DINOV2_PATCH) * DINOV2_PATCH)


def _resnet_out(side: int) -> int:
    # conv1 (stride 2, pad 3, k 7), maxpool (stride 2, pad 1, k 3), then three stride-2 stages.
    side = (side + 2 * 3 - 7) // 2 + 1
    side = (side + 2 * 1 - 3) // 2 + 1
    for _ in range(3):
        side = (side + 2 * 1 - 3) // 2 + 1
    return side
