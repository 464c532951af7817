"""Learned rounding of a static-int8 encoder's weights (AdaRound-like), one convolution at a time.

Rounding each weight to the nearest step of its channel's int8 grid is what onnxruntime does, and
on a trained ResNet18 that rounding alone is half of the int8 tokens' error and flips 2-4% of a
policy head's decisions. Which way a weight rounds (down or up) costs nothing at run time, so here
it is chosen, per convolution, to reproduce that convolution's fp32 output: its input is the int8
graph's own activation (earlier convolutions already rounded as learned), its target the fp32
graph's output on the same images, and a soft up/down choice per weight is trained by gradient
descent with a term that pushes every choice to 0 or 1 (Nagel et al. 2020, "Up or Down? Adaptive
Rounding for Post-Training Quantization"). Only the rounding moves: the per-channel scales, the
biases and the activation ranges stay as calibrated, so the graph's kernels and speed do not
change. The objective is local (one layer's output on calibration images, thousands of positions
per image), not the head's logits on a few samples, so it has far more data than parameters per
choice; a convolution whose learned rounding does not reproduce its output better than the nearest
rounding on the calibration images keeps the nearest one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F

from export.qdq_mirror import QDQMirror, mirror_of, nearest_int8

log = logging.getLogger(__name__)

# The rectified sigmoid's stretch and the regulariser's weight and annealing, as in the paper.
ZETA, GAMMA = 1.1, -0.1
REGULARISER_WEIGHT = 0.01
BETA_START, BETA_END = 20.0, 2.0
WARMUP = 0.2  # share of the iterations before the regulariser starts
# A convolution keeps its learned rounding only where it cuts its output error on the calibration
# images by more than this share (a smaller gain is a weight or two at a tie, not learning).
MIN_GAIN = 1e-3


@dataclass(frozen=True)
class RoundingResult:
    """What the learned rounding did, for the export's report."""

    images: int
    convolutions: int
    learned: int  # convolutions that kept the learned rounding (the rest: nearest)
    flipped: float  # share of all the convolutions' weights rounded the other way than nearest
    output_error_before: float  # mean over convolutions of its output's relative error, nearest rounding
    output_error_after: float
    seconds: float

    def summary(self) -> str:
        return (f"int8 weights' rounding learned on {self.images} calibration images ({self.seconds:.0f} s): "
                f"{self.learned} of {self.convolutions} convolutions kept it, {self.flipped:.1%} of the weights "
                f"rounded the other way than nearest; convolution output error against fp32 "
                f"{self.output_error_before:.4f} -> {self.output_error_after:.4f} (mean relative)")


def _rectified(v: torch.Tensor) -> torch.Tensor:
    """The soft rounding choice in [0, 1]: 0 = down, 1 = up."""
    return (torch.sigmoid(v) * (ZETA - GAMMA) + GAMMA).clamp(0, 1)


def _initial(fraction: torch.Tensor) -> torch.Tensor:
    """The logits whose soft choice equals ``fraction``: the start is the unrounded weight itself."""
    p = ((fraction - GAMMA) / (ZETA - GAMMA)).clamp(1e-4, 1 - 1e-4)
    return torch.log(p / (1 - p))


def _relu_follows(mirror: QDQMirror, node: onnx.NodeProto, consumers: dict[str, list[onnx.NodeProto]]) -> bool:
    """Whether the convolution's output goes through a ReLU (a node, or one its QuantizeLinear fused)."""
    for consumer in consumers.get(node.output[0], []):
        if consumer.op_type == "Relu":
            return True
        if consumer.op_type == "QuantizeLinear" and mirror.fuses_relu(consumer):
            return True
    return False


def _output_error(conv: Callable[[torch.Tensor], torch.Tensor], inputs: torch.Tensor, target: torch.Tensor,
                  relu: bool, chunk: int = 8) -> tuple[float, torch.Tensor]:
    """The convolution's squared output error against ``target`` over every image, relative to the
    target's, and its outputs (which the graph passes on where this rounding is kept)."""
    error = norm = 0.0
    outs = []
    with torch.no_grad():
        for i in range(0, len(inputs), chunk):
            out = conv(inputs[i:i + chunk])
            outs.append(out)
            want = target[i:i + chunk]
            if relu:
                out, want = F.relu(out), F.relu(want)
            error += float(((out - want) ** 2).sum())
            norm += float((want ** 2).sum())
    return (error / max(norm, 1e-30)) ** 0.5, torch.cat(outs)


def _learn_one(weight: torch.Tensor, scales: torch.Tensor, conv: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
               inputs: torch.Tensor, target: torch.Tensor, relu: bool, settings,
               rng: np.random.Generator) -> torch.Tensor:
    """The int8 integers of one convolution's weight on its grid of ``scales``, rounded as learned."""
    grid = weight / scales
    floor = torch.floor(grid)
    v = torch.nn.Parameter(_initial(grid - floor))
    optimizer = torch.optim.Adam([v], lr=settings.rounding_lr)
    iterations, batch = settings.rounding_iterations, min(settings.rounding_batch, len(inputs))
    warm = int(WARMUP * iterations)
    for step in range(iterations):
        index = torch.from_numpy(np.sort(rng.choice(len(inputs), batch, replace=False)))
        out = conv(inputs[index], scales * (floor + _rectified(v)).clamp(-128, 127))
        want = target[index]
        if relu:
            out, want = F.relu(out), F.relu(want)
        loss = ((out - want) ** 2).sum(1).mean()
        if step >= warm:
            progress = (step - warm) / max(1, iterations - warm)
            beta = BETA_END + (BETA_START - BETA_END) * (1 - progress)
            loss = loss + REGULARISER_WEIGHT * (1 - (2 * _rectified(v) - 1).abs().pow(beta)).sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        return (floor + (_rectified(v) >= 0.5).float()).clamp(-128, 127)


def learn_rounding(mirror: QDQMirror, images: np.ndarray, settings,
                   say: Callable[[str], None] | None = None) -> tuple[dict[str, torch.Tensor], RoundingResult]:
    """Each convolution's int8 weight integers, rounded to reproduce its fp32 output on ``images``.

    ``images``: (M, H, W, 3) uint8 calibration images (the encoder's input), of which a seeded
    ``settings.rounding_images`` are used. The convolutions are visited in graph order, the int8
    graph's activations passed on with each convolution's rounding as decided, the fp32 graph's
    beside them. Returns the integers by convolution and what it did.
    """
    say = say or log.info
    began = time.monotonic()
    rng = np.random.default_rng(settings.rounding_seed)
    chosen = np.sort(rng.choice(len(images), min(settings.rounding_images, len(images)), replace=False))
    x = torch.from_numpy(np.ascontiguousarray(images[chosen]))
    plan = mirror.plan
    consumers: dict[str, list[onnx.NodeProto]] = {}
    last_use: dict[str, int] = {}
    for index, (node, _) in enumerate(plan):
        for name in node.input:
            consumers.setdefault(name, []).append(node)
            last_use[name] = index
    source = mirror.model.graph.input[0].name
    quantized: dict[str, torch.Tensor] = {source: x}
    exact: dict[str, torch.Tensor] = {source: x}
    rounded: dict[str, torch.Tensor] = {}
    kept = flipped = total = 0
    before, after = [], []
    convolutions = sum(node.op_type == "Conv" for node, _ in plan)
    with torch.no_grad():
        for index, (node, attrs) in enumerate(plan):
            target = mirror.run_node(node, attrs, exact, quantize=False)
            if node.op_type != "Conv":
                out = mirror.run_node(node, attrs, quantized)
            else:
                weight = mirror.weights[node.name].detach()
                nearest, scales = nearest_int8(weight)

                def conv(inputs: torch.Tensor, w: torch.Tensor, node=node, attrs=attrs) -> torch.Tensor:
                    return mirror.run_node(node, attrs, {node.input[0]: inputs}, weight=w)

                inputs, relu = quantized[node.input[0]], _relu_follows(mirror, node, consumers)
                with torch.enable_grad():
                    learned = _learn_one(weight, scales, conv, inputs, target, relu, settings, rng)
                (error_nearest, out_nearest), (error_learned, out_learned) = (
                    _output_error(lambda i, w=w: conv(i, w), inputs, target, relu)
                    for w in (nearest * scales, learned * scales))
                keep = error_learned < (1 - MIN_GAIN) * error_nearest
                choice, out = (learned, out_learned) if keep else (nearest, out_nearest)
                rounded[node.name] = choice
                kept += int(keep)
                flipped += int((choice != nearest).sum())
                total += choice.numel()
                before.append(error_nearest)
                after.append(error_learned if keep else error_nearest)
                say(f"int8 rounding {len(before)}/{convolutions} {node.name}: output error {error_nearest:.4f} -> "
                    f"{error_learned:.4f}" + ("" if keep else " (kept nearest)"))
            for values, value in ((quantized, out), (exact, target)):
                if value is not None:
                    values[node.output[0]] = value
                for name in node.input:
                    if last_use.get(name) == index and name != source:
                        values.pop(name, None)
    result = RoundingResult(len(chosen), convolutions, kept, flipped / max(1, total), float(np.mean(before or [0])),
                            float(np.mean(after or [0])), time.monotonic() - began)
    return rounded, result


def round_int8_encoder(qdq: Path, fp32_encoder: Path, images: np.ndarray, settings,
                       say: Callable[[str], None] | None = None) -> RoundingResult:
    """Rewrite ``qdq``'s int8 weights (quantized from ``fp32_encoder``) with the rounding learned on ``images``."""
    mirror = mirror_of(qdq, fp32_encoder)
    rounded, result = learn_rounding(mirror, images, settings, say)
    mirror.save(qdq, rounded)
    return result
