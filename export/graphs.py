"""The policy split into the two graphs of a bundle, and their export with torch's dynamo exporter.

``encoder.onnx`` takes uint8 RGB views (N, H, W, 3) and does the scaling and ImageNet
normalisation itself, so no deployment can forget or reorder it; ``head.onnx`` takes the current
and goal tokens (B, V, C, h, w) and returns the logits (B, 3, 3). The runtime runs the encoder
on the goal views once per episode and on the current views every step.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import warnings
from pathlib import Path

import torch
from torch import nn

from policy.config import BOX_FEATURES
from policy.model import NavigationPolicy
from runtime.errors import UserError

log = logging.getLogger(__name__)

ENCODER_INPUT = "views"
ENCODER_OUTPUT = "tokens"
HEAD_INPUTS = ("current_tokens", "goal_tokens")
BOX_INPUTS = ("current_box", "goal_box")
HEAD_OUTPUT = "logits"


def head_inputs(config) -> tuple[str, ...]:
    """The head graph's input names: the tokens, and the object boxes for a gsam2 head that takes them."""
    return HEAD_INPUTS + (BOX_INPUTS if config.box_inputs else ())


class EncoderGraph(nn.Module):
    """uint8 RGB views (N, H, W, 3) -> feature maps (N, C, h, w)."""

    def __init__(self, policy: NavigationPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        images = views.permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return self.policy.encode_images(images)


class HeadGraph(nn.Module):
    """Current and goal tokens (B, V, C, h, w) -> logits (B, 3, 3)."""

    def __init__(self, policy: NavigationPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, current_tokens: torch.Tensor, goal_tokens: torch.Tensor) -> torch.Tensor:
        return self.policy.head(current_tokens, goal_tokens)


def encoder_example(policy: NavigationPolicy, num_images: int = 2) -> torch.Tensor:
    """An example input for tracing; more than one image so the batch dimension stays dynamic."""
    height, width = policy.config.image_size
    return torch.zeros(num_images, height, width, 3, dtype=torch.uint8)


class BoxHeadGraph(nn.Module):
    """gsam2 tokens (B, 1, 256, gh, gw) and object boxes (B, 5) of current and goal -> logits (B, 3, 3)."""

    def __init__(self, policy: NavigationPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, current_tokens: torch.Tensor, goal_tokens: torch.Tensor, current_box: torch.Tensor,
                goal_box: torch.Tensor) -> torch.Tensor:
        return self.policy.head(current_tokens, goal_tokens, current_box, goal_box)


def head_example(policy: NavigationPolicy, batch: int = 2) -> tuple[torch.Tensor, ...]:
    shape = (batch, *policy.config.token_shape)
    boxes = (torch.rand(batch, BOX_FEATURES), torch.rand(batch, BOX_FEATURES)) if policy.config.box_inputs else ()
    return (torch.rand(shape), torch.rand(shape), *boxes)


@contextlib.contextmanager
def _export_environment():
    """Quiet, reproducible exporter: no torch.compile checks in transformers, no warning flood."""
    previous = os.environ.get("TRANSFORMERS_DISABLE_TORCH_CHECK")
    os.environ["TRANSFORMERS_DISABLE_TORCH_CHECK"] = "1"
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
        if previous is None:
            os.environ.pop("TRANSFORMERS_DISABLE_TORCH_CHECK", None)
        else:
            os.environ["TRANSFORMERS_DISABLE_TORCH_CHECK"] = previous


def export_graph(
    module: nn.Module,
    example: tuple[torch.Tensor, ...],
    input_names: tuple[str, ...],
    output_name: str | tuple[str, ...],
    path: Path,
    opset: int,
) -> Path:
    """Export ``module`` to one self-contained ONNX file with a dynamic batch dimension.

    ``input_names`` must be the names of ``module.forward``'s arguments.
    """
    module.eval()  # the outermost module: dynamo would otherwise export BatchNorm in training mode
    batch = torch.export.Dim("batch", min=1, max=4096)
    dynamic_shapes = {name: {0: batch} for name in input_names}
    with _export_environment(), torch.no_grad():
        try:
            program = torch.onnx.export(
                module,
                example,
                dynamo=True,
                input_names=list(input_names),
                output_names=[output_name] if isinstance(output_name, str) else list(output_name),
                dynamic_shapes=dynamic_shapes,
                opset_version=opset,
                optimize=True,
                verbose=False,
                report=False,
            )
        except Exception as exc:
            raise UserError(f"torch.onnx.export failed for {path.name}: {_root_cause(exc)}") from None
    # One file per graph: all are far below 2 GB, and a separate .onnx.data is easy to lose.
    program.save(str(path), external_data=False)
    return path


def _root_cause(exc: BaseException) -> str:
    """The innermost exception's first line, without the exporter's colour codes."""
    while exc.__cause__ is not None:
        exc = exc.__cause__
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
    first = text.splitlines()[0] if text else ""
    return f"{type(exc).__name__}: {first}"[:300]


def export_encoder(policy: NavigationPolicy, path: Path, opset: int) -> Path:
    graph = EncoderGraph(policy).eval()
    context: contextlib.AbstractContextManager = contextlib.nullcontext()
    if policy.config.encoder == "dinov2-s":
        from policy.dinov2 import fixed_position_embeddings

        context = fixed_position_embeddings(policy.encoder, *policy.config.image_size)
    with context:
        return export_graph(graph, (encoder_example(policy),), (ENCODER_INPUT,), ENCODER_OUTPUT, path, opset)


def export_head(policy: NavigationPolicy, path: Path, opset: int) -> Path:
    graph = (BoxHeadGraph if policy.config.box_inputs else HeadGraph)(policy).eval()
    return export_graph(graph, head_example(policy), head_inputs(policy.config), HEAD_OUTPUT, path, opset)
