"""Per-layer int8 sensitivity of a static-QDQ encoder, and the same graph with its worst layers in fp32.

A few convolutions cost most of int8's disagreement with fp32 (typically the first, whose input
is the raw image, and the last, whose output is the head's tokens). Each one is measured alone:
the graph with only that convolution in int8 and every other one in fp32, stepped through the fp32
head on the calibration half's samples (never the held-out half the checks judge on), against the
fp32 graph. The ``quantization.fp32_layers`` convolutions that cost the most are then kept in fp32
in the shipped graph: the Q/DQ pair on their input is bypassed and their weights are stored as
floats (their int8 grid values, as calibrated and fine-tuned); their input is clipped to the range
its int8 form could hold (which keeps a Relu the quantizer folded into it) without the rounding.
Their outputs stay quantized for the next layer, so the rest of the graph, its ranges and kernels
are as calibrated.
"""

from __future__ import annotations

import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import numpy_helper

from export.calibration import Frames
from export.graphs import ENCODER_INPUT, HEAD_INPUTS
from export.sessions import check_session


@dataclass(frozen=True)
class LayerCost:
    """What quantizing one convolution alone costs: all-three agreement with fp32 lost, and the mean
    of the samples' largest |logit diff|, on the calibration half's samples."""

    node: str
    agreement_lost: float
    mean_logit_diff: float

    def to_dict(self) -> dict[str, float | str]:
        return asdict(self)


def quantized_convs(model: onnx.ModelProto) -> list[str]:
    """Names of the convolutions whose weights come through a DequantizeLinear, in graph order."""
    producers = {out: node for node in model.graph.node for out in node.output}
    return [node.name for node in model.graph.node if node.op_type == "Conv" and len(node.input) > 1
            and getattr(producers.get(node.input[1]), "op_type", "") == "DequantizeLinear"]


def _dequantized(node: onnx.NodeProto, initializers: dict[str, onnx.TensorProto]) -> np.ndarray | None:
    """The float values a DequantizeLinear of an initializer computes (None for an activation's)."""
    if node.input[0] not in initializers:
        return None
    values = numpy_helper.to_array(initializers[node.input[0]]).astype(np.float32)
    scale = numpy_helper.to_array(initializers[node.input[1]]).astype(np.float32)
    zero = (numpy_helper.to_array(initializers[node.input[2]]).astype(np.float32)
            if len(node.input) > 2 and node.input[2] else np.zeros_like(scale))
    if scale.ndim == 1 and values.ndim > 1:  # per channel, along the DequantizeLinear's axis
        axis = next((a.i for a in node.attribute if a.name == "axis"), 1) % values.ndim
        shape = [1] * values.ndim
        shape[axis] = -1
        scale, zero = scale.reshape(shape), zero.reshape(shape)
    return (values - zero) * scale


def keep_fp32(model: onnx.ModelProto, names: set[str]) -> onnx.ModelProto:
    """A copy of the QDQ ``model`` in which the convolutions ``names`` compute in fp32."""
    out = onnx.ModelProto()
    out.CopyFrom(model)
    graph = out.graph
    producers = {o: node for node in graph.node for o in node.output}
    initializers = {i.name: i for i in graph.initializer}
    ordered = []  # the nodes in order, each Clip just before its convolution
    for node in graph.node:
        ordered.append(node)
        if node.op_type != "Conv" or node.name not in names:
            continue
        dq = producers.get(node.input[0])
        q = producers.get(dq.input[0]) if dq is not None and dq.op_type == "DequantizeLinear" else None
        if q is not None and q.op_type == "QuantizeLinear":
            clip = _clip(graph, q, initializers, node.name)
            node.input[0] = clip.output[0]
            ordered.insert(len(ordered) - 1, clip)
        for slot in range(1, len(node.input)):
            dq = producers.get(node.input[slot])
            if dq is None or dq.op_type != "DequantizeLinear":
                continue
            values = _dequantized(dq, initializers)
            if values is not None:
                name = f"{node.name}_fp32_input{slot}"
                graph.initializer.append(numpy_helper.from_array(values, name))
                node.input[slot] = name
    copies = [onnx.NodeProto() for _ in ordered]
    for copy, node in zip(copies, ordered):
        copy.CopyFrom(node)
    del graph.node[:]
    graph.node.extend(copies)
    _prune(graph)
    return out


def _clip(graph: onnx.GraphProto, q: onnx.NodeProto, initializers: dict[str, onnx.TensorProto],
          name: str) -> onnx.NodeProto:
    """The activation a QuantizeLinear reads, clipped to the range it can represent, without the
    rounding: where the quantizer folded a Relu into that range (zero point at the bottom), the
    Clip keeps it."""
    scale = float(numpy_helper.to_array(initializers[q.input[1]]))
    zero = numpy_helper.to_array(initializers[q.input[2]]) if len(q.input) > 2 and q.input[2] else np.uint8(0)
    info = np.iinfo(zero.dtype)
    bounds = {"min": (info.min - float(zero)) * scale, "max": (info.max - float(zero)) * scale}
    for key, value in bounds.items():
        graph.initializer.append(numpy_helper.from_array(np.asarray(value, np.float32), f"{name}_fp32_{key}"))
    return onnx.helper.make_node("Clip", [q.input[0], f"{name}_fp32_min", f"{name}_fp32_max"], [f"{name}_fp32_clipped"],
                                 name=f"{name}_fp32_clip")


def _prune(graph: onnx.GraphProto) -> None:
    """Drop the nodes and initializers nothing reads any more (the bypassed Q/DQ pairs)."""
    outputs = {o.name for o in graph.output}
    while True:
        read = outputs | {i for node in graph.node for i in node.input}
        dead = [node for node in graph.node if not any(o in read for o in node.output)]
        if not dead:
            break
        for node in dead:
            graph.node.remove(node)
    read = {i for node in graph.node for i in node.input} | outputs
    for init in [i for i in graph.initializer if i.name not in read]:
        graph.initializer.remove(init)


def layer_costs(qdq: Path, fp32_encoder: ort.InferenceSession, head: ort.InferenceSession,
                token_shape: tuple[int, ...], frames: Frames, threads: int = 0) -> list[LayerCost]:
    """Each quantized convolution's cost alone (see the module's docstring), most costly first."""
    model = onnx.load(str(qdq))
    convs = quantized_convs(model)
    shape = (1, *token_shape)

    def decide(encoder: ort.InferenceSession) -> np.ndarray:
        logits = []
        for views, goal in zip(frames.views, frames.goals):
            current, target = (encoder.run(None, {ENCODER_INPUT: x})[0].reshape(shape) for x in (views, goal))
            logits.append(head.run(None, {HEAD_INPUTS[0]: current, HEAD_INPUTS[1]: target})[0][0])
        return np.asarray(logits)  # (N, 3, 3)

    reference = decide(fp32_encoder)
    costs = []
    with tempfile.TemporaryDirectory(prefix="lm-sensitivity-") as tmp:
        variant = Path(tmp) / "one-int8-convolution.onnx"
        for name in convs:
            onnx.save(keep_fp32(model, set(convs) - {name}), str(variant))
            alone = decide(check_session(variant, threads, int8=True))
            agree = (alone.argmax(-1) == reference.argmax(-1)).all(axis=1).mean()
            diff = np.abs(alone - reference).reshape(len(alone), -1).max(axis=1).mean()
            costs.append(LayerCost(name, float(1 - agree), float(diff)))
    return sorted(costs, key=lambda c: (-c.agreement_lost, -c.mean_logit_diff))


def keep_costliest_fp32(qdq: Path, costs: list[LayerCost], count: int) -> list[str]:
    """Rewrite ``qdq`` with its ``count`` costliest convolutions in fp32; return their names."""
    names = [c.node for c in costs[:count]]
    onnx.save(keep_fp32(onnx.load(str(qdq)), set(names)), str(qdq))
    return names
