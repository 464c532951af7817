"""Quantization-aware fine-tuning of a static-int8 encoder's weights, with its calibrated ranges kept.

onnxruntime's static QDQ rounds every convolution weight to the nearest step of its channel's
int8 grid. Which way a weight near a rounding boundary goes costs nothing in size or speed, but
decides how far the int8 tokens drift from the fp32 ones, and a policy head flips its near-tie
decisions on that drift (measured on a ResNet18-uni head at 224x224: weights rounded alone cost
2.5 points of all-three agreement). Here the QDQ graph itself runs in torch: activations
fake-quantized with the scales and zero points it was calibrated with, weights with their
per-channel int8 grid (absmax / 127, as onnxruntime computes it), gradients passed straight
through the rounding. Its convolution weights and biases are nudged, on the calibration frames
only, so that the head's logits on the int8 tokens follow those on the fp32 tokens, and the graph
is written back with the new int8 weights. Its activation ranges, and so its kernels and speed,
stay those calibrated; the exporter's checks then judge it on the held-out frames as before.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import numpy_helper
from torch import nn

from export.calibration import Frames
from export.graphs import ENCODER_INPUT
from export.sessions import check_session
from policy.model import NavigationPolicy
from configs.errors import UserError

log = logging.getLogger(__name__)

#: The operators of a static-QDQ CNN encoder that the torch mirror runs.
MIRRORED_OPS = ("Transpose", "Cast", "Sub", "Add", "QuantizeLinear", "DequantizeLinear", "Conv", "MaxPool", "Relu")

def _attributes(node: onnx.NodeProto) -> dict:
    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _symmetric_pads(node: onnx.NodeProto, pads: list[int]) -> list[int]:
    half = len(pads) // 2
    if pads[:half] != pads[half:]:
        raise UserError(f"int8 fine-tuning: {node.op_type} {node.name} pads its input unevenly ({pads}); "
                        "set quantization.finetune_epochs=0")
    return pads[:half]


def weight_scales(weight: torch.Tensor) -> torch.Tensor:
    """onnxruntime's per-channel symmetric int8 step: the channel's largest |weight| / 127."""
    return (weight.detach().abs().flatten(1).amax(1) / 127).clamp_min(1e-12)


class QDQMirror(nn.Module):
    """A static-QDQ encoder graph run in torch, its convolution weights and biases trainable.

    ``prepared`` is the fp32 graph that was quantized (after onnxruntime's pre-processing): its
    weights, not their int8 roundings, are where the fine-tuning starts. With ``quantize=False``
    the mirror is that fp32 graph (the fused ReLUs of the QDQ graph applied).
    """

    def __init__(self, qdq: Path, prepared: Path) -> None:
        super().__init__()
        self.model = onnx.load(str(qdq))
        fp32 = onnx.load(str(prepared))
        self.constants = {i.name: numpy_helper.to_array(i) for i in self.model.graph.initializer}
        fp32_weights = {i.name: numpy_helper.to_array(i) for i in fp32.graph.initializer}
        fp32_convs = {n.name: n for n in fp32.graph.node if n.op_type == "Conv"}
        self.producer = {out: n for n in self.model.graph.node for out in n.output}
        unknown = sorted({n.op_type for n in self.model.graph.node} - set(MIRRORED_OPS))
        if unknown:
            raise UserError(f"int8 fine-tuning runs {', '.join(MIRRORED_OPS)}; this encoder also has "
                            f"{', '.join(unknown)}: set quantization.finetune_epochs=0")
        self.weights, self.biases = nn.ParameterDict(), nn.ParameterDict()
        for node in self.model.graph.node:
            if node.op_type != "Conv":
                continue
            source = fp32_convs.get(node.name)
            if source is None:
                raise UserError(f"int8 fine-tuning: convolution {node.name} of the int8 graph is not in the fp32 one; "
                                "set quantization.finetune_epochs=0")
            self.weights[node.name] = nn.Parameter(torch.from_numpy(fp32_weights[source.input[1]].copy()))
            if len(source.input) > 2 and source.input[2]:
                self.biases[node.name] = nn.Parameter(torch.from_numpy(fp32_weights[source.input[2]].copy()))
        self._float = {k: torch.from_numpy(v.astype(np.float32)) for k, v in self.constants.items()
                       if v.dtype.kind == "f"}
        self._plan = [(node, _attributes(node)) for node in self.model.graph.node]  # read once, run every step

    def _qparams(self, node: onnx.NodeProto) -> tuple[float, int]:
        return float(self.constants[node.input[1]]), int(self.constants[node.input[2]])

    def forward(self, views: torch.Tensor, quantize: bool = True) -> torch.Tensor:
        values: dict[str, torch.Tensor] = {self.model.graph.input[0].name: views}
        for node, attrs in self._plan:
            ins = [values[name] if name in values else self._float.get(name) for name in node.input]
            op = node.op_type
            if op == "Transpose":
                out = ins[0].permute(*attrs["perm"])
            elif op == "Cast":
                out = ins[0].float()
            elif op == "Sub":
                out = ins[0] - ins[1]
            elif op == "Add":
                out = ins[0] + ins[1]
            elif op == "Relu":
                out = F.relu(ins[0])
            elif op == "QuantizeLinear":
                scale, zero = self._qparams(node)
                dtype = self.constants[node.input[2]].dtype
                low, high = (0, 255) if dtype == np.uint8 else (-128, 127)
                if quantize:
                    out = torch.fake_quantize_per_tensor_affine(ins[0], scale, zero, low, high)
                else:  # only the clipping a fused ReLU does
                    out = ins[0].clamp_min(0) if zero == low else ins[0]
            elif op == "DequantizeLinear":
                if node.input[0] not in values:
                    continue  # a weight or bias: the Conv takes its trainable float copy
                out = ins[0]
            elif op == "Conv":
                weight = self.weights[node.name]
                if quantize:
                    scales = weight_scales(weight)
                    weight = torch.fake_quantize_per_channel_affine(
                        weight, scales, torch.zeros_like(scales, dtype=torch.int32), 0, -128, 127)
                bias = self.biases[node.name] if node.name in self.biases else None
                out = F.conv2d(ins[0], weight, bias, attrs.get("strides", 1),
                               _symmetric_pads(node, list(attrs.get("pads", [0, 0, 0, 0]))),
                               attrs.get("dilations", 1), attrs.get("group", 1))
            else:  # MaxPool
                out = F.max_pool2d(ins[0], attrs["kernel_shape"], attrs.get("strides"),
                                   _symmetric_pads(node, list(attrs.get("pads", [0, 0, 0, 0]))),
                                   attrs.get("dilations", 1), bool(attrs.get("ceil_mode", 0)))
            values[node.output[0]] = out
        return values[self.model.graph.output[0].name]

    def save(self, out: Path) -> None:
        """The QDQ graph with the current weights as per-channel int8 and the biases as int32."""
        initializers = {i.name: i for i in self.model.graph.initializer}

        def put(name: str, array: np.ndarray) -> None:
            initializers[name].CopyFrom(numpy_helper.from_array(array, name))

        for node in self.model.graph.node:
            if node.op_type != "Conv":
                continue
            weight = self.weights[node.name].detach()
            scales = weight_scales(weight)
            quantized = torch.round(weight / scales.view(-1, *[1] * (weight.dim() - 1))).clamp(-128, 127)
            weight_dq = self.producer[node.input[1]]
            put(weight_dq.input[0], quantized.numpy().astype(np.int8))
            put(weight_dq.input[1], scales.numpy().astype(np.float32))
            if node.name in self.biases:
                input_scale, _ = self._qparams(self.producer[node.input[0]])
                bias_scales = (input_scale * scales).numpy().astype(np.float32)
                bias_dq = self.producer[node.input[2]]
                bias = np.round(self.biases[node.name].detach().numpy() / bias_scales)
                put(bias_dq.input[0], np.clip(bias, -2 ** 31, 2 ** 31 - 1).astype(np.int32))
                put(bias_dq.input[1], bias_scales)
        onnx.save(self.model, str(out))


@dataclass(frozen=True)
class FinetuneResult:
    """What the fine-tuning did, for the export's report."""

    epochs: int
    samples: int
    steps: int
    logit_mse_before: float
    logit_mse_after: float
    token_error_before: float
    token_error_after: float
    seconds: float

    def summary(self) -> str:
        return (f"int8 weights fine-tuned on {self.samples} calibration samples ({self.epochs} epochs, {self.steps} steps, "
                f"{self.seconds:.0f} s): against fp32, head logit MSE {self.logit_mse_before:.4f} -> "
                f"{self.logit_mse_after:.4f}, token MSE (in token stds) {self.token_error_before:.4f} -> "
                f"{self.token_error_after:.4f}")


def _fp32_tokens(fp32_encoder: Path, frames: Frames) -> tuple[torch.Tensor, torch.Tensor]:
    session = check_session(fp32_encoder, threads=0)
    encode = lambda views: session.run(None, {ENCODER_INPUT: views})[0]  # noqa: E731
    return (torch.from_numpy(np.stack([encode(v) for v in frames.views])),
            torch.from_numpy(np.stack([encode(g) for g in frames.goals])))


@contextmanager
def _frozen(module: nn.Module) -> Iterator[None]:
    """The policy's own weights take no gradients while the encoder's int8 copy is trained through it."""
    flags = [(p, p.requires_grad) for p in module.parameters()]
    try:
        for parameter, _ in flags:
            parameter.requires_grad_(False)
        yield
    finally:
        for parameter, flag in flags:
            parameter.requires_grad_(flag)


def finetune_int8_encoder(qdq: Path, fp32_encoder: Path, policy: NavigationPolicy, frames: Frames, settings,
                          log_line: Callable[[str], None] | None = None) -> FinetuneResult:
    """Rewrite ``qdq``'s int8 weights so that ``policy``'s head decides on its tokens as on ``fp32_encoder``'s.

    ``frames``: the calibration samples (never the hold-out the checks use). ``settings``: the
    export config's ``quantization`` section (finetune_epochs, finetune_lr, finetune_batch,
    finetune_token_weight, finetune_seed). The token term is weighed by the head's own per-channel
    token scale, as the head weighs its inputs.
    """
    with _frozen(policy):
        return _finetune(qdq, fp32_encoder, policy.eval(), frames, settings, log_line or log.info)


def _finetune(qdq: Path, fp32_encoder: Path, policy: NavigationPolicy, frames: Frames, settings,
              say: Callable[[str], None]) -> FinetuneResult:
    from onnxruntime.quantization.shape_inference import quant_pre_process

    began = time.monotonic()
    head = policy.head
    with tempfile.TemporaryDirectory(prefix="lm-finetune-") as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(fp32_encoder), str(prepared), skip_symbolic_shape=True)
        mirror = QDQMirror(qdq, prepared)
    current32, goal32 = _fp32_tokens(fp32_encoder, frames)
    scale = policy.token_std.reshape(1, 1, -1, 1, 1)
    count, batch = len(frames), min(settings.finetune_batch, len(frames))
    with torch.no_grad():
        target = torch.cat([head(current32[i:i + 16], goal32[i:i + 16]) for i in range(0, count, 16)])

    def logits_of(index: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        images = np.concatenate([frames.views[index], frames.goals[index]])
        tokens = mirror(torch.from_numpy(images.reshape(-1, *images.shape[2:])))
        tokens = tokens.view(2, len(index), *current32.shape[1:])
        token_error = (((tokens[0] - current32[index]) / scale) ** 2).mean() + \
            (((tokens[1] - goal32[index]) / scale) ** 2).mean()
        return head(tokens[0], tokens[1]), token_error

    def errors() -> tuple[float, float]:
        """(head logit MSE, token MSE) over the samples, against fp32."""
        parts = []
        with torch.no_grad():
            for i in range(0, count, batch):
                logits, token_error = logits_of(np.arange(i, min(i + batch, count)))
                parts.append((F.mse_loss(logits, target[i:i + batch]).item(), token_error.item() / 2))
        logit, token = np.mean(parts, axis=0)
        return float(logit), float(token)

    before = errors()
    optimizer = torch.optim.Adam(mirror.parameters(), lr=settings.finetune_lr)
    per_epoch = count // batch
    total = settings.finetune_epochs * per_epoch
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, max(1, total))
    order = np.random.default_rng(settings.finetune_seed)
    for epoch in range(settings.finetune_epochs):
        shuffled = order.permutation(count)
        running = 0.0
        for k in range(per_epoch):
            index = np.sort(shuffled[k * batch:(k + 1) * batch])
            logits, token_error = logits_of(index)
            loss = F.mse_loss(logits, target[index]) + settings.finetune_token_weight * token_error
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            running += float(loss.detach())
        say(f"int8 fine-tuning epoch {epoch + 1}/{settings.finetune_epochs}: loss {running / max(1, per_epoch):.4f}")
    after = errors()
    mirror.save(qdq)
    return FinetuneResult(settings.finetune_epochs, count, total, before[0], after[0], before[1], after[1],
                          time.monotonic() - began)
