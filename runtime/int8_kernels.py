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
"""

from __future__ import annotations

import logging
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from configs.errors import UserError

log = logging.getLogger(__name__)

CHOICES = ("auto", "gemm", "indirect")
_INT8 = 3  # onnx.TensorProto.INT8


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


@dataclass(frozen=True)
class Routing:
    """What ``route_to_qgemm`` did to one graph."""

    routed: int  # convolutions moved to the QGEMM kernel
    kept: int  # int8 convolutions left on the indirect kernel (too shallow, or weights at -128)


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


def session_source(path: Path, choice: str, min_depth: int) -> tuple[str | bytes, Routing | None]:
    """What to open a session on: the graph file itself, or (QGEMM chosen for this CPU and the
    graph has int8 convolutions deep enough) the rewritten graph's bytes."""
    if resolve(choice) != "gemm":
        return str(path), None
    import onnx

    try:
        model = onnx.load(str(path))
    except Exception as exc:  # noqa: BLE001 - protobuf's DecodeError and friends: a damaged file
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"{path} is not a readable ONNX graph ({reason}): re-export the bundle") from None
    routing = route_to_qgemm(model, min_depth)
    if not routing.routed:
        return str(path), routing
    log.info("%s: %d int8 convolutions on QGEMM, %d on the indirect kernel", path.name, routing.routed, routing.kept)
    return model.SerializeToString(), routing
