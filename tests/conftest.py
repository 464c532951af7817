"""Shared fixtures: tiny, seeded policies so the suite stays fast on two cores."""

from __future__ import annotations

import pytest

# Small sizes that still exercise every code path: ResNet18 at 64x64 gives a 2x2 map per view,
# DINOv2 with two blocks at 28x42 gives 2x3 patches, gsam2-head pools to a 4x4 grid.
TINY = {
    "resnet18": {"image_size": (64, 64)},
    "dinov2-s": {"image_size": (28, 42), "dinov2_layers": 2},
    "gsam2-head": {"gsam2_grid": (4, 4)},
}


def tiny_config(encoder: str, attention: str = "uni", **extra):
    from policy import PolicyConfig

    return PolicyConfig(encoder=encoder, attention=attention, **{**TINY[encoder], **extra})


def tiny_policy(encoder: str, attention: str = "uni", seed: int = 0, **extra):
    import torch

    from policy import build_policy

    torch.manual_seed(seed)
    return build_policy(tiny_config(encoder, attention, **extra)).eval()


def example_inputs(policy, batch: int = 1, seed: int = 0):
    """Random (current, goal) inputs shaped for ``policy.forward``."""
    import torch

    generator = torch.Generator().manual_seed(seed)
    config = policy.config
    if config.encoder == "gsam2-head":
        shape = (batch, *config.token_shape)
    else:
        shape = (batch, len(config.views), 3, *config.image_size)
    return torch.rand(shape, generator=generator), torch.rand(shape, generator=generator)


@pytest.fixture
def tiny():
    return tiny_policy


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory):
    """A ResNet18-uni bundle at 64x64 with seeded random weights, exported once per session."""
    from export.bundle import export_bundle

    out = tmp_path_factory.mktemp("bundle") / "tiny-resnet18-uni"
    export_bundle(tiny_policy("resnet18", "uni", seed=2), out)
    return out
