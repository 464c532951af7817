"""A static-QDQ encoder graph run in torch: the mirror that int8 fine-tuning and learned rounding train.

onnxruntime's QDQ graph, node by node: activations fake-quantized with the scales and zero points
they were calibrated with, convolution weights on their per-channel int8 grid (absmax / 127, as
onnxruntime computes it), so gradients reach the float weights through the rounding; ``save``
writes the graph back with new int8 weights and int32 biases, ops and activation ranges unchanged.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import numpy_helper
from torch import nn

from configs.errors import UserError

#: The operators of a static-QDQ CNN encoder that the torch mirror runs.
MIRRORED_OPS = ("Transpose", "Cast", "Sub", "Add", "QuantizeLinear", "DequantizeLinear", "Conv", "MaxPool", "Relu")

def _attributes(node: onnx.NodeProto) -> dict:
    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _symmetric_pads(node: onnx.NodeProto, pads: list[int]) -> list[int]:
    half = len(pads) // 2
    if pads[:half] != pads[half:]:
        raise UserError(f"int8 fine-tuning: {node.op_type} {node.name} pads its input unevenly ({pads}); "
                        "set quantization.finetune_epochs=0 and quantization.weight_rounding=nearest")
    return pads[:half]


def weight_scales(weight: torch.Tensor) -> torch.Tensor:
    """onnxruntime's per-channel symmetric int8 step: the channel's largest |weight| / 127."""
    return (weight.detach().abs().flatten(1).amax(1) / 127).clamp_min(1e-12)


def nearest_int8(weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``weight`` rounded to the nearest step of its channel's int8 grid, as onnxruntime rounds it:
    (the integers, the per-channel scales shaped to broadcast against ``weight``)."""
    scales = weight_scales(weight).view(-1, *[1] * (weight.dim() - 1))
    return torch.round(weight.detach() / scales).clamp(-128, 127), scales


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
                            f"{', '.join(unknown)}: set quantization.finetune_epochs=0 and quantization.weight_rounding=nearest")
        self.weights, self.biases = nn.ParameterDict(), nn.ParameterDict()
        for node in self.model.graph.node:
            if node.op_type != "Conv":
                continue
            source = fp32_convs.get(node.name)
            if source is None:
                raise UserError(f"int8 fine-tuning: convolution {node.name} of the int8 graph is not in the fp32 one; "
                                "set quantization.finetune_epochs=0 and quantization.weight_rounding=nearest")
            self.weights[node.name] = nn.Parameter(torch.from_numpy(fp32_weights[source.input[1]].copy()))
            if len(source.input) > 2 and source.input[2]:
                self.biases[node.name] = nn.Parameter(torch.from_numpy(fp32_weights[source.input[2]].copy()))
        self._float = {k: torch.from_numpy(v.astype(np.float32)) for k, v in self.constants.items()
                       if v.dtype.kind == "f"}
        self._plan = [(node, _attributes(node)) for node in self.model.graph.node]  # read once, run every step

    def qparams(self, node: onnx.NodeProto) -> tuple[float, int]:
        """A QuantizeLinear's (or DequantizeLinear's) scale and zero point."""
        return float(self.constants[node.input[1]]), int(self.constants[node.input[2]])

    def forward(self, views: torch.Tensor, quantize: bool = True) -> torch.Tensor:
        values: dict[str, torch.Tensor] = {self.model.graph.input[0].name: views}
        for node, attrs in self._plan:
            out = self.run_node(node, attrs, values, quantize)
            if out is not None:
                values[node.output[0]] = out
        return values[self.model.graph.output[0].name]

    @property
    def plan(self) -> list[tuple[onnx.NodeProto, dict]]:
        """The graph's nodes in order, each with its attributes."""
        return self._plan

    def run_node(self, node: onnx.NodeProto, attrs: dict, values: dict[str, torch.Tensor], quantize: bool = True,
                 weight: torch.Tensor | None = None) -> torch.Tensor | None:
        """One node on ``values`` (its output, or None for a weight's or bias's DequantizeLinear).
        A Conv takes ``weight`` where given instead of its own (fake-quantized) weight."""
        ins = [values[name] if name in values else self._float.get(name) for name in node.input]
        op = node.op_type
        if op == "Transpose":
            return ins[0].permute(*attrs["perm"])
        if op == "Cast":
            return ins[0].float()
        if op == "Sub":
            return ins[0] - ins[1]
        if op == "Add":
            return ins[0] + ins[1]
        if op == "Relu":
            return F.relu(ins[0])
        if op == "QuantizeLinear":
            scale, zero = self.qparams(node)
            low, high = self.quantized_range(node)
            if quantize:
                return torch.fake_quantize_per_tensor_affine(ins[0], scale, zero, low, high)
            return ins[0].clamp_min(0) if self.fuses_relu(node) else ins[0]  # only the clipping a fused ReLU does
        if op == "DequantizeLinear":
            # A weight or bias: the Conv takes its trainable float copy.
            return ins[0] if node.input[0] in values else None
        if op == "Conv":
            if weight is None:
                weight = self.weights[node.name]
                if quantize:
                    weight = self.fake_quantized(weight)
            bias = self.biases[node.name] if node.name in self.biases else None
            return F.conv2d(ins[0], weight, bias, attrs.get("strides", 1),
                            _symmetric_pads(node, list(attrs.get("pads", [0, 0, 0, 0]))),
                            attrs.get("dilations", 1), attrs.get("group", 1))
        # MaxPool
        return F.max_pool2d(ins[0], attrs["kernel_shape"], attrs.get("strides"),
                            _symmetric_pads(node, list(attrs.get("pads", [0, 0, 0, 0]))),
                            attrs.get("dilations", 1), bool(attrs.get("ceil_mode", 0)))

    def fuses_relu(self, node: onnx.NodeProto) -> bool:
        """Whether a QuantizeLinear's range starts at zero: onnxruntime folded a ReLU into it."""
        return self.qparams(node)[1] == self.quantized_range(node)[0]

    def quantized_range(self, node: onnx.NodeProto) -> tuple[int, int]:
        """A QuantizeLinear's integer range: uint8 or int8."""
        return (0, 255) if self.constants[node.input[2]].dtype == np.uint8 else (-128, 127)

    @staticmethod
    def fake_quantized(weight: torch.Tensor) -> torch.Tensor:
        """``weight`` on its per-channel int8 grid, rounded to nearest, gradients passed straight through."""
        scales = weight_scales(weight)
        return torch.fake_quantize_per_channel_affine(weight, scales, torch.zeros_like(scales, dtype=torch.int32),
                                                      0, -128, 127)

    def save(self, out: Path, rounded: dict[str, torch.Tensor] | None = None) -> None:
        """The QDQ graph with the current weights as per-channel int8 (``rounded``'s integers where it has
        a convolution's, else rounded to nearest) and the biases as int32."""
        initializers = {i.name: i for i in self.model.graph.initializer}

        def put(name: str, array: np.ndarray) -> None:
            initializers[name].CopyFrom(numpy_helper.from_array(array, name))

        for node in self.model.graph.node:
            if node.op_type != "Conv":
                continue
            nearest, scales = nearest_int8(self.weights[node.name])
            scales = scales.flatten()
            quantized = (rounded or {}).get(node.name, nearest)
            weight_dq = self.producer[node.input[1]]
            put(weight_dq.input[0], quantized.numpy().astype(np.int8))
            put(weight_dq.input[1], scales.numpy().astype(np.float32))
            if node.name in self.biases:
                input_scale, _ = self.qparams(self.producer[node.input[0]])
                bias_scales = (input_scale * scales).numpy().astype(np.float32)
                bias_dq = self.producer[node.input[2]]
                bias = np.round(self.biases[node.name].detach().numpy() / bias_scales)
                put(bias_dq.input[0], np.clip(bias, -2 ** 31, 2 ** 31 - 1).astype(np.int32))
                put(bias_dq.input[1], bias_scales)
        onnx.save(self.model, str(out))


def mirror_of(qdq: Path, fp32_encoder: Path) -> QDQMirror:
    """The torch mirror of ``qdq``, its float weights those of ``fp32_encoder`` as onnxruntime prepared it."""
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory(prefix="lm-finetune-") as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(fp32_encoder), str(prepared), skip_symbolic_shape=True)
        return QDQMirror(qdq, prepared)
