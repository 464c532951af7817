"""The thesis' action decoder, shared by every policy: an MLP ending in three 3-class heads."""

from __future__ import annotations

from torch import nn

#: Heads of the action output, in order, and what each class means.
HEADS = ("x", "y", "yaw")
NUM_CLASSES = 3


def action_decoder(in_features: int, hidden: int, layers: int) -> nn.Sequential:
    """``layers`` Linear layers with ReLU between them, ending in 3 heads x 3 classes."""
    modules: list[nn.Module] = []
    width = in_features
    for _ in range(layers - 1):
        modules += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
        width = hidden
    modules.append(nn.Linear(width, len(HEADS) * NUM_CLASSES))
    return nn.Sequential(*modules)
