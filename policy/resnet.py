"""ResNet18 written so that torchvision's state-dict keys load into it, without torchvision.

torchvision does not work with the pinned torch, but the thesis' encoder is
``torchvision.models.resnet18`` with ImageNet weights: this module reproduces its parameter
names exactly (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.0``, ``fc`` ...),
so ``resnet18-f37072fd.pth`` and checkpoints trained with torchvision load with ``strict=True``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from configs.errors import UserError


class BasicBlock(nn.Module):
    """torchvision's ``BasicBlock``: two 3x3 convolutions with a residual connection."""

    expansion = 1

    def __init__(self, in_planes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_planes != planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_planes, planes, 1, stride=stride, bias=False),
                nn.BatchNorm2d(planes),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18Trunk(nn.Module):
    """The convolution trunk of ResNet18 (no avgpool, no fc): images -> 512 x H/32 x W/32."""

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._stage(64, 64, stride=1)
        self.layer2 = self._stage(64, 128, stride=2)
        self.layer3 = self._stage(128, 256, stride=2)
        self.layer4 = self._stage(256, 512, stride=2)
        self._init_weights()

    @staticmethod
    def _stage(in_planes: int, planes: int, stride: int) -> nn.Sequential:
        return nn.Sequential(BasicBlock(in_planes, planes, stride), BasicBlock(planes, planes, 1))

    def _init_weights(self) -> None:
        # torchvision's initialisation, so an untrained model behaves like torchvision's.
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.after_conv1(self.conv1(x))

    def after_conv1(self, x: torch.Tensor) -> torch.Tensor:
        """The trunk from the first convolution's output on (the exported encoder has its own first convolution)."""
        x = self.maxpool(self.relu(self.bn1(x)))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class ResNet18(ResNet18Trunk):
    """Full torchvision-layout ResNet18 (trunk + avgpool + fc), the shape of its weight files."""

    def __init__(self, num_classes: int = 1000) -> None:
        super().__init__()
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512, num_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.flatten(self.avgpool(super().forward(x)), 1))


def describe_key_mismatch(missing: list[str], unexpected: list[str]) -> str:
    """One-line summary naming the first missing and first unexpected key."""
    parts = []
    if missing:
        parts.append(f"{len(missing)} missing (first: {missing[0]})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected (first: {unexpected[0]})")
    return ", ".join(parts)


def load_torchvision_resnet18(path: str | Path) -> ResNet18Trunk:
    """Load a torchvision ``resnet18`` weight file (e.g. ``resnet18-f37072fd.pth``) strictly.

    The file is loaded into the full torchvision layout with ``strict=True``; the trunk is returned.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"ResNet18 weights {path} do not exist: pass the path of resnet18-f37072fd.pth")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise UserError(f"cannot read ResNet18 weights {path}: {type(exc).__name__}: {str(exc).splitlines()[0]}") from None
    if not isinstance(state, dict):
        raise UserError(f"{path} is not a state_dict (found {type(state).__name__}): save model.state_dict()")
    state = {k.removeprefix("module."): v for k, v in state.items()}
    full = ResNet18(num_classes=state["fc.weight"].shape[0] if "fc.weight" in state else 1000)
    check_state_dict_keys(full, state, f"{path} is not a torchvision resnet18 state_dict")
    load_strict(full, state, str(path))
    trunk = ResNet18Trunk()
    trunk.load_state_dict({k: v for k, v in full.state_dict().items() if not k.startswith("fc.")}, strict=True)
    return trunk


def check_state_dict_keys(module: nn.Module, state: dict, problem: str) -> None:
    """Raise ``UserError`` naming the first missing and unexpected key when the key sets differ."""
    expected = list(module.state_dict())
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in set(expected)]
    if missing or unexpected:
        raise UserError(f"{problem}: {describe_key_mismatch(missing, unexpected)}")


def load_strict(module: nn.Module, state: dict, source: str) -> None:
    """``load_state_dict(strict=True)`` with a shape mismatch reported as one line."""
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        detail = next((line.strip() for line in str(exc).splitlines() if "size mismatch" in line), str(exc).splitlines()[0])
        raise UserError(f"{source} does not match the architecture: {detail}") from None
