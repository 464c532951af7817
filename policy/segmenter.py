"""A compact category segmenter: camera views -> per-category target masks, for the geometry policy.

The object-geometry policy sees the target only through its masks. Grounding DINO + SAM2 take
seconds a step on a CPU; this network takes a few milliseconds for four views, so a robot without
a GPU gets masks at the loop's rate. It is a small U-Net of depthwise-separable convolutions
(MobileNet-style): an encoder down to 1/32 of the image, a decoder back up with a skip from every
level, and a 1x1 convolution to one logit per category and pixel, upsampled to the input's size.

The graph takes the camera frames as they come, uint8 (B, H, W, 3) RGB, and normalises them
inside, as the other bundles' encoders do. ``SegmenterConfig.categories`` names its output
channels; ``vocabulary`` maps a prompt's words to them ("green chair" -> "chair").

Checkpoints: ``{"format": "lastmeter.segmenter/1", "config": {...}, "state_dict": {...}}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from configs.errors import UserError
from configs.loader import build_dataclass, to_dict

SEGMENTER_FORMAT = "lastmeter.segmenter/1"
#: ImageNet statistics, as the other encoders normalise (0-255 scale).
MEAN = (0.485 * 255, 0.456 * 255, 0.406 * 255)
STD = (0.229 * 255, 0.224 * 255, 0.225 * 255)


@dataclass(frozen=True)
class SegmenterConfig:
    """The network's shape and what its output channels mean."""

    # Output channels, one per category, in order.
    categories: tuple[str, ...] = ("chair",)
    # Prompt words -> category (a word that is a category's name maps to it without an entry).
    vocabulary: dict[str, str] = field(default_factory=lambda: {
        "chairs": "chair", "seat": "chair", "stool": "chair", "armchair": "chair", "office chair": "chair"})
    # Channels of the five encoder levels (1/2 to 1/32 of the image).
    widths: tuple[int, int, int, int, int] = (8, 24, 48, 96, 160)
    # Input size (height, width) the graph is exported at; views of another size are resized to it.
    input_size: tuple[int, int] = (224, 224)

    def __post_init__(self) -> None:
        if not self.categories or len(set(self.categories)) != len(self.categories):
            raise ValueError("segmenter: categories must be distinct and at least one")
        if len(self.widths) != 5 or min(self.widths) < 1:
            raise ValueError("segmenter: widths must be five positive channel counts")
        if min(self.input_size) < 32:
            raise ValueError("segmenter: input_size must be at least 32x32")
        unknown = sorted(set(self.vocabulary.values()) - set(self.categories))
        if unknown:
            raise ValueError(f"segmenter: the vocabulary maps to unknown categories {unknown}")

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SegmenterConfig:
        return build_dataclass(cls, dict(data), "segmenter")


def _conv(cin: int, cout: int, stride: int = 1, kernel: int = 3, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, kernel, stride, kernel // 2, groups=groups, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class Separable(nn.Sequential):
    """Depthwise 3x3 (with ``stride``) then pointwise 1x1, each with batch norm and ReLU."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__(_conv(cin, cin, stride, 3, cin), _conv(cin, cout, 1, 1))


def _resize(x: torch.Tensor, size) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class Segmenter(nn.Module):
    """uint8 views (B, H, W, 3) -> logits (B, categories, H, W)."""

    def __init__(self, config: SegmenterConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or SegmenterConfig()
        a, b, c, d, e = config.widths
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))
        self.stem = _conv(3, a, 2)
        self.down1 = Separable(a, b, 2)
        self.down2 = nn.Sequential(Separable(b, c, 2), Separable(c, c))
        self.down3 = nn.Sequential(Separable(c, d, 2), Separable(d, d))
        self.down4 = nn.Sequential(Separable(d, e, 2), Separable(e, e))
        self.up3 = _conv(e + d, d, kernel=1)
        self.up2 = _conv(d + c, c, kernel=1)
        self.up1 = nn.Sequential(_conv(c + b, b, kernel=1), Separable(b, b))
        self.up0 = _conv(b + a, a, kernel=1)
        self.classifier = nn.Conv2d(a, len(config.categories), 1)
        # What the training recipe measured (held-out IoU, the epoch), carried into the manifest.
        self.training_info: dict = {}

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        x = (views.permute(0, 3, 1, 2).float() - self.mean) / self.std
        s0 = self.stem(x)
        s1 = self.down1(s0)
        s2 = self.down2(s1)
        s3 = self.down3(s2)
        s4 = self.down4(s3)
        y = self.up3(torch.cat([_resize(s4, s3.shape[-2:]), s3], 1))
        y = self.up2(torch.cat([_resize(y, s2.shape[-2:]), s2], 1))
        y = self.up1(torch.cat([_resize(y, s1.shape[-2:]), s1], 1))
        y = self.up0(torch.cat([_resize(y, s0.shape[-2:]), s0], 1))
        return _resize(self.classifier(y), x.shape[-2:])


def save_segmenter(model: Segmenter, path: str | Path, extra: dict | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": SEGMENTER_FORMAT, "config": model.config.to_dict(), "state_dict": model.state_dict(),
                **({"training": extra} if extra else {})}, path)
    return path


def load_segmenter(path: str | Path) -> Segmenter:
    """A segmenter checkpoint written by ``lm-train --recipe segmenter``; anything else is refused in one line."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"segmenter checkpoint {path} does not exist: train one with lm-train --recipe segmenter")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt or foreign file raises many different types
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"{path} is not a segmenter checkpoint ({reason[:120]}): pass a file from lm-train --recipe segmenter") from None
    if not isinstance(data, dict) or data.get("format") != SEGMENTER_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise UserError(f"{path} is not a segmenter checkpoint (format {found!r}, expected {SEGMENTER_FORMAT!r}): "
                        "pass a file from lm-train --recipe segmenter")
    try:
        model = Segmenter(SegmenterConfig.from_dict(data["config"]))
        model.load_state_dict(data["state_dict"])
        model.training_info = dict(data.get("training") or {})
    except (KeyError, ValueError, TypeError, RuntimeError, UserError) as exc:
        reason = str(exc).splitlines()[0]
        raise UserError(f"{path} does not load as a segmenter ({reason[:160]}): re-train it with this lastmeter") from None
    return model.eval()
