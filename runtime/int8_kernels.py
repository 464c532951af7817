"""Which of onnxruntime's int8 convolution kernels a static-QDQ graph runs on this CPU.

onnxruntime's CPU ``QLinearConv`` has two kernels for int8 weights. When every weight zero
point is 0 (the symmetric per-channel weights that ``lm-export --precision int8`` writes) it runs
its indirect convolution, written for AVX2, AVX512-VNNI and NEON; with any other zero point it
runs im2col and its QGEMM, which MLAS runs on AMX tiles where the CPU has them. Measured on a
2-core Xeon with AMX-INT8 (ResNet18, 4 views at 224x224): QGEMM takes each 3x3 convolution of
layers 2-4 (K = C*3*3 >= 1152) from 0.9-1.3 ms to 0.5-0.8 ms and is slower for layer 1 and the
1x1 convolutions; the int8 step graph goes from 30.1 to 25.6 ms with the same outputs.

The switch is exact: weights ``q - 1`` with zero point ``-1`` dequantize to the values of ``q``
with zero point 0, and symmetric int8 weights lie in [-127, 127], so ``q - 1`` never saturates
(a convolution whose weights reach -128 is left as it is). It is done when a session is opened,
so one bundle runs the faster kernel on each robot computer.

Without VNNI or AMX (x86 with AVX2 or AVX-512BW alone) onnxruntime's uint8 x int8 products are
summed in pairs into int16 (``vpmaddubsw``), which saturates when the uint8 values are large. They
are, everywhere, for a convolution whose input has a zero point far from 0: MLAS multiplies the
stored uint8 values and subtracts the zero point afterwards. In a ResNet18 that is the first
convolution, whose input is the normalised image (zero point about 140); every later input follows
a Relu (zero point 0, mostly small values). ``inference.int8_saturation_guard`` gives such a
convolution uint8 weights ``q + 128`` with zero point 128 (the same numbers), which onnxruntime
runs on its uint8 x uint8 kernel, exact in int32. Measured on a 2-core AMD EPYC with AVX2 only
(a trained ResNet18-uni at 224x224, 150 MAP 2 renders): the int8 tokens' error against fp32 goes
from 5.4% to 4.0%, the QDQ arithmetic's own, the median |logit error| from 0.24 to 0.13, and the
all-three agreement of int8 alone from 92.0% to 95.3%, at the same speed (one layer, K = 147).
"""

from __future__ import annotations

import logging
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from configs.errors import UserError

log = logging.getLogger(__name__)

CHOICES = ("auto", "gemm", "indirect")
GUARD_CHOICES = ("auto", "on", "off")
_INT8 = 3  # onnx.TensorProto.INT8
_UINT8 = 2  # onnx.TensorProto.UINT8


def cpu_flags(cpuinfo: str | None = None) -> set[str]:
    """The CPU's feature flags from Linux ``/proc/cpuinfo`` (or ``cpuinfo``'s text); empty elsewhere."""
    if cpuinfo is None:
        if platform.system() != "Linux":
            return set()
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[-1].split())
    return set()


def cpu_has_amx_int8(cpuinfo: str | None = None) -> bool:
    """True when the CPU (Linux ``/proc/cpuinfo`` flags, or ``cpuinfo``'s text) has AMX-INT8."""
    return "amx_int8" in cpu_flags(cpuinfo)


def u8s8_is_exact(cpuinfo: str | None = None) -> bool:
    """Whether onnxruntime's uint8 x int8 products are exact on this CPU: on x86 only with VNNI or
    AMX. Without them (AVX2, AVX-512BW alone) MLAS multiplies with ``vpmaddubsw``, whose int16 sums
    saturate, so int8 graphs compute slightly other numbers than their QDQ arithmetic, and a
    routed convolution can differ from the indirect kernel's (measured on an AVX-512BW Xeon
    without VNNI: 3% of a test convolution's outputs off by up to 0.64)."""
    if platform.machine().lower() not in ("x86_64", "amd64", "i386", "i686") and cpuinfo is None:
        return True
    return bool(cpu_flags(cpuinfo) & {"avx512_vnni", "avx_vnni", "amx_int8"})


def resolve(choice: str, cpuinfo: str | None = None) -> str:
    """``inference.int8_conv`` -> the kernel to use: auto means QGEMM where AMX-INT8 is present."""
    if choice not in CHOICES:
        raise ValueError(f"inference.int8_conv must be one of {', '.join(CHOICES)}, not {choice!r}")
    if choice == "auto":
        return "gemm" if cpu_has_amx_int8(cpuinfo) else "indirect"
    if choice == "gemm" and not u8s8_is_exact(cpuinfo):
        log.warning("inference.int8_conv=gemm on a CPU without VNNI or AMX: QGEMM's int16 sums can saturate, so "
                    "the int8 convolutions may not compute what lm-export checked; use auto or indirect here")
    return choice


def guards_saturation(choice: str, cpuinfo: str | None = None) -> bool:
    """``inference.int8_saturation_guard`` -> whether offset-input convolutions get exact uint8
    weights: auto means where this CPU's uint8 x int8 sums saturate (``u8s8_is_exact`` is false)."""
    if choice not in GUARD_CHOICES:
        raise ValueError(f"inference.int8_saturation_guard must be one of {', '.join(GUARD_CHOICES)}, not {choice!r}")
    return choice == "on" or (choice == "auto" and not u8s8_is_exact(cpuinfo))


@dataclass(frozen=True)
class Routing:
    """What ``route_to_qgemm`` and ``route_offset_inputs_to_u8u8`` did to one graph."""

    routed: int  # convolutions moved to the QGEMM kernel
    kept: int  # int8 convolutions left on the indirect kernel (too shallow, or weights at -128)
    exact: int = 0  # offset-input convolutions given uint8 weights (the exact uint8 x uint8 kernel)


def route_offset_inputs_to_u8u8(model) -> int:
    """Give every int8-weight convolution whose uint8 input has a nonzero zero point uint8 weights
    ``q + 128`` with zero point ``zp + 128`` (dequantizing to the same values); returns how many. In place.

    onnxruntime then runs it on its uint8 x uint8 kernel, whose sums cannot saturate, instead of the
    uint8 x int8 one whose int16 pair sums do on CPUs without VNNI (module docstring)."""
    from onnx import numpy_helper

    graph = model.graph
    initializers = {i.name: i for i in graph.initializer}
    producers = {output: node for node in graph.node for output in node.output}
    uses: dict[str, int] = {}
    for node in graph.node:
        for name in node.input:
            uses[name] = uses.get(name, 0) + 1

    def dequantize_of(name: str) -> tuple[Any, Any] | None:
        """(values, zero point) initializers of the DequantizeLinear that makes ``name``, if it is one."""
        node = producers.get(name)
        if node is None or node.op_type != "DequantizeLinear" or len(node.input) < 3:
            return None
        values, zero_point = initializers.get(node.input[0]), initializers.get(node.input[2])
        return None if zero_point is None else (values, zero_point)

    def to_uint8(tensor) -> None:
        tensor.CopyFrom(numpy_helper.from_array((numpy_helper.to_array(tensor).astype(np.int16) + 128).astype(np.uint8),
                                                tensor.name))

    moved = 0
    for conv in graph.node:
        if conv.op_type != "Conv" or len(conv.input) < 2:
            continue
        source, weights = dequantize_of(conv.input[0]), dequantize_of(conv.input[1])
        if source is None or weights is None or weights[0] is None:
            continue
        (_, input_zero_point), (weight, zero_point) = source, weights
        # (weights or zero points that another node reads too are left as they are)
        if (input_zero_point.data_type != _UINT8 or not numpy_helper.to_array(input_zero_point).any()
                or weight.data_type != _INT8 or zero_point.data_type != _INT8
                or uses[weight.name] > 1 or uses[zero_point.name] > 1):
            continue
        to_uint8(weight)
        to_uint8(zero_point)
        moved += 1
    return moved


def route_to_qgemm(model, min_depth: int) -> Routing:
    """Give the int8 weights of every convolution with K = C_in * kh * kw >= ``min_depth`` the
    zero point -1 (weights shifted by -1 to match), so onnxruntime runs it on QGEMM. In place."""
    from onnx import numpy_helper

    graph = model.graph
    initializers = {i.name: i for i in graph.initializer}
    conv_weights = {node.input[1] for node in graph.node if node.op_type == "Conv" and len(node.input) > 1}
    routed = kept = 0
    for node in graph.node:
        if node.op_type != "DequantizeLinear" or node.output[0] not in conv_weights or len(node.input) < 3:
            continue
        weight, zero_point = initializers.get(node.input[0]), initializers.get(node.input[2])
        if weight is None or zero_point is None or weight.data_type != _INT8 or len(weight.dims) != 4:
            continue
        q = numpy_helper.to_array(weight)
        zeros = numpy_helper.to_array(zero_point)
        if int(np.prod(weight.dims[1:])) < min_depth or q.min() == -128 or zeros.any():
            kept += 1
            continue
        weight.CopyFrom(numpy_helper.from_array((q.astype(np.int16) - 1).astype(np.int8), weight.name))
        zero_point.CopyFrom(numpy_helper.from_array(np.full(zeros.shape, -1, np.int8), zero_point.name))
        routed += 1
    return Routing(routed, kept)


def session_source(path: Path, choice: str, min_depth: int, guard: str = "auto") -> tuple[str | bytes, Routing | None]:
    """What to open a session on: the graph file itself, or (QGEMM chosen for this CPU and the
    graph has int8 convolutions deep enough, or the saturation guard moved a convolution) the
    rewritten graph's bytes."""
    gemm, exact = resolve(choice) == "gemm", guards_saturation(guard)
    if not gemm and not exact:
        return str(path), None
    import onnx

    try:
        model = onnx.load(str(path))
    except Exception as exc:  # noqa: BLE001 - protobuf's DecodeError and friends: a damaged file
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"{path} is not a readable ONNX graph ({reason}): re-export the bundle") from None
    # The guard first: the convolutions it moves have uint8 weights, which QGEMM's routing leaves alone.
    moved = route_offset_inputs_to_u8u8(model) if exact else 0
    routing = Routing(**{**vars(route_to_qgemm(model, min_depth) if gemm else Routing(0, 0)), "exact": moved})
    if not routing.routed and not routing.exact:
        return str(path), routing if gemm else None
    log.info("%s: %d int8 convolutions on QGEMM, %d on the indirect kernel, %d with uint8 weights (exact)",
             path.name, routing.routed, routing.kept, routing.exact)
    return model.SerializeToString(), routing
