"""The policy split into the two graphs of a bundle, and their export with torch's dynamo exporter.

``encoder.onnx`` takes uint8 RGB views (N, H, W, 3) and does the scaling and ImageNet
normalisation itself, so no deployment can forget or reorder it; ``head.onnx`` takes the current
and goal tokens (B, V, C, h, w) and returns the logits (B, 3, 3). These two are the checked
contract. For image-encoder policies the bundle also carries the same policy split for speed:
``goal.onnx`` (goal tokens -> the head's goal-only work: attention keys and values, the goal's
share of the first decoder layer) run once per episode, and ``step.onnx`` (the encoder and the
rest of the head in one graph: views and goal state -> logits and the views' tokens), one
session run per step.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import re
import warnings
from pathlib import Path

import torch
from torch import nn

from policy.config import BOX_FEATURES
from policy.model import NavigationPolicy
from policy.resnet import ResNet18Trunk
from configs.errors import UserError

log = logging.getLogger(__name__)

ENCODER_INPUT = "views"
ENCODER_OUTPUT = "tokens"
HEAD_INPUTS = ("current_tokens", "goal_tokens")
BOX_INPUTS = ("current_box", "goal_box")
HEAD_OUTPUT = "logits"
GOAL_INPUT = "goal_tokens"
GOAL_STATE = ("goal_keys", "goal_values", "goal_decoder", "goal_queries")
STEP_OUTPUTS = (HEAD_OUTPUT, "view_tokens")


def goal_state_names(config) -> tuple[str, ...]:
    """The goal state's tensors: bi attention adds the goal-to-current queries."""
    return GOAL_STATE if config.attention == "bi" else GOAL_STATE[:3]


def head_inputs(config) -> tuple[str, ...]:
    """The head graph's input names: the tokens, and the object boxes for a gsam2 head that takes them."""
    return HEAD_INPUTS + (BOX_INPUTS if config.box_inputs else ())


class PolicyGraph(nn.Module):
    """One part of the policy as a module whose ``forward`` arguments are the graph's inputs."""

    def __init__(self, policy: NavigationPolicy) -> None:
        super().__init__()
        self.policy = policy


class EncoderGraph(PolicyGraph):
    """uint8 RGB views (N, H, W, 3) -> feature maps (N, C, h, w).

    A ResNet18's ImageNet normalisation is folded into its first convolution: ``(x / 255 - mean)
    / std`` through ``conv1`` equals ``x - 255 mean`` through ``conv1`` with its weights divided by
    ``255 std`` per input channel, padding included (a zero of the shifted image is a zero of the
    normalised one). The graph then does one subtraction per pixel instead of a division, a
    subtraction and a division (measured: about 3 ms of a 33 ms int8 encoder at 4 x 224 x 224).

    The mean is stored at the full image shape, not broadcast from (1, 3, 1, 1): onnxruntime
    moves the subtraction to the NHWC input, where a per-channel constant broadcasts over runs of
    3 values (2.4 ms for 4 x 224 x 224); the full-shape one is a plain elementwise op (0.24 ms).
    """

    def __init__(self, policy: NavigationPolicy) -> None:
        super().__init__(policy)
        self.first_conv: nn.Conv2d | None = None
        if isinstance(policy.encoder, ResNet18Trunk):
            self.first_conv = copy.deepcopy(policy.encoder.conv1)
            with torch.no_grad():
                self.first_conv.weight.div_((255.0 * policy.std).view(1, 3, 1, 1))
            height, width = policy.config.image_size
            mean = (255.0 * policy.mean.view(1, 3, 1, 1)).expand(1, 3, height, width).contiguous()
            self.register_buffer("pixel_mean", mean, persistent=False)

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        images = views.permute(0, 3, 1, 2).to(torch.float32)
        if self.first_conv is None:
            return self.policy.encode_images(images / 255.0)
        return self.policy.encoder.after_conv1(self.first_conv(images - self.pixel_mean))


class HeadGraph(PolicyGraph):
    """Current and goal tokens (B, V, C, h, w) -> logits (B, 3, 3)."""

    def forward(self, current_tokens: torch.Tensor, goal_tokens: torch.Tensor) -> torch.Tensor:
        return self.policy.head(current_tokens, goal_tokens)


class GoalGraph(PolicyGraph):
    """Goal tokens (B, V, C, h, w) -> the goal state of ``NavigationPolicy.goal_state``."""

    def forward(self, goal_tokens: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.policy.goal_state(goal_tokens)


class StepHeadGraph(PolicyGraph):
    """Current tokens and a uni-attention goal state -> logits (B, 3, 3)."""

    def forward(self, current_tokens: torch.Tensor, goal_keys: torch.Tensor, goal_values: torch.Tensor,
                goal_decoder: torch.Tensor) -> torch.Tensor:
        return self.policy.head_from_goal_state(current_tokens, goal_keys, goal_values, goal_decoder)


class BiStepHeadGraph(StepHeadGraph):
    """Current tokens and a bi-attention goal state (with the goal's queries) -> logits (B, 3, 3)."""

    def forward(self, current_tokens: torch.Tensor, goal_keys: torch.Tensor, goal_values: torch.Tensor,  # type: ignore[override]
                goal_decoder: torch.Tensor, goal_queries: torch.Tensor) -> torch.Tensor:
        return self.policy.head_from_goal_state(current_tokens, goal_keys, goal_values, goal_decoder, goal_queries)


def encoder_example(policy: NavigationPolicy, num_images: int = 2) -> torch.Tensor:
    """An example input for tracing; more than one image so the batch dimension stays dynamic."""
    height, width = policy.config.image_size
    return torch.zeros(num_images, height, width, 3, dtype=torch.uint8)


class BoxHeadGraph(PolicyGraph):
    """gsam2 tokens (B, 1, 256, gh, gw) and object boxes (B, 5) of current and goal -> logits (B, 3, 3)."""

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


def export_goal_graphs(policy: NavigationPolicy, goal_path: Path, step_head_path: Path, opset: int) -> tuple[Path, Path]:
    """``goal.onnx`` and the head part of ``step.onnx`` (current tokens + goal state -> logits)."""
    current, goal = head_example(policy)
    with torch.no_grad():
        state = policy.goal_state(goal)
    names = goal_state_names(policy.config)
    export_graph(GoalGraph(policy).eval(), (goal,), (GOAL_INPUT,), names, goal_path, opset)
    step = (BiStepHeadGraph if policy.config.attention == "bi" else StepHeadGraph)(policy).eval()
    export_graph(step, (current, *state), (HEAD_INPUTS[0], *names), HEAD_OUTPUT, step_head_path, opset)
    return goal_path, step_head_path


def compose_step(encoder: Path, step_head: Path, out: Path, token_shape: tuple[int, ...]) -> Path:
    """``step.onnx``: the encoder's graph feeding the step head's, in one model (one session run a step).

    The views' tokens (1, V, C, h, w) are a second output, which ``set_goal`` reads for the goal views.
    """
    import numpy as np
    import onnx
    from onnx import compose, helper, numpy_helper

    first, second = onnx.load(str(encoder)), onnx.load(str(step_head))
    for model in (first, second):
        del model.metadata_props[:]
    shape = (1, *token_shape)
    batched = f"{ENCODER_OUTPUT}_batch_of_one"
    first.graph.initializer.append(numpy_helper.from_array(np.array(shape, np.int64), batched + "_shape"))
    first.graph.node.extend([helper.make_node("Reshape", [ENCODER_OUTPUT, batched + "_shape"], [batched]),
                             helper.make_node("Identity", [batched], [STEP_OUTPUTS[1]])])
    del first.graph.output[:]
    first.graph.output.extend([helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, shape)
                               for name in (batched, STEP_OUTPUTS[1])])
    second = compose.add_prefix(second, "head/", rename_inputs=False, rename_outputs=False)
    second.ir_version = first.ir_version = max(first.ir_version, second.ir_version)
    merged = compose.merge_models(first, second, io_map=[(batched, HEAD_INPUTS[0])])
    onnx.save(merged, str(out))
    return out
