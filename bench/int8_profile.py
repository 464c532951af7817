"""Where an int8 bundle's step goes, node by node, and how far it is from this CPU's int8 floor.

    python -m bench.int8_profile BUNDLE [--steps 30] [--json FILE]

Profiles the bundle's encoder graph (its views: the step's image work) with onnxruntime's own
profiler, as the runtime opens it (session options, the int8 kernel routing), and sums the node
times by operator and by node. The floor is the graph's int8 multiply-accumulates (every
convolution whose weights are int8, at the bundle's image size and view count) over this CPU's
measured int8 throughput: the faster of onnxruntime's MatMulInteger (uint8 x int8) on a large
square product and its QLinearConv on a ResNet-sized 3x3 layer, timed in the same process.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import helper, numpy_helper

from configs.errors import UserError, run_reporting_errors


def int8_macs(path: Path, views: int, size: tuple[int, int]) -> tuple[int, int]:
    """(int8 multiply-accumulates, all convolution ones) of one step of the encoder at ``path``."""
    model = onnx.load(str(path))
    graph = model.graph
    for dim, value in zip(graph.input[0].type.tensor_type.shape.dim, (views, *size, 3)):
        dim.ClearField("dim_param")
        dim.dim_value = value
    inferred = onnx.shape_inference.infer_shapes(model)
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in list(inferred.graph.value_info) + list(inferred.graph.output)}
    initializers = {i.name: i for i in graph.initializer}
    producers = {o: node for node in graph.node for o in node.output}
    int8 = total = 0
    for node in graph.node:
        if node.op_type not in ("Conv", "QLinearConv", "ConvInteger") or node.output[0] not in shapes:
            continue
        weight_name = node.input[3] if node.op_type == "QLinearConv" else node.input[1]
        dq = producers.get(weight_name)
        quantized = node.op_type != "Conv" or (dq is not None and dq.op_type == "DequantizeLinear")
        source = dq.input[0] if dq is not None and dq.op_type == "DequantizeLinear" else weight_name
        if source not in initializers:
            continue
        weight = initializers[source].dims  # (out, in / group, kh, kw)
        macs = int(np.prod(shapes[node.output[0]])) * int(np.prod(weight[1:]))
        total += macs
        int8 += macs if quantized else 0
    return int8, total


def _timed(model, feeds: dict, macs: int, runs: int, threads: int) -> float:
    """Multiply-accumulates a second of one onnxruntime run of ``model`` on ``feeds`` (median of ``runs``)."""
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
    session = ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    session.run(None, feeds)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        session.run(None, feeds)
        times.append(time.perf_counter() - start)
    return macs / float(np.median(times))


def int8_throughputs(side: int = 1024, channels: int = 256, pixels: int = 28, runs: int = 10,
                     threads: int = 0) -> dict[str, float]:
    """Multiply-accumulates a second of onnxruntime's two uint8 x int8 kernel families on this CPU: a
    square MatMulInteger (``side``) and a 3x3 QLinearConv of ``channels`` in and out on four
    ``pixels`` x ``pixels`` maps (ResNet18's third stage). Their best is the floor's rate: which is
    faster depends on the CPU and the shapes."""
    rng = np.random.default_rng(0)
    uint8, scalar = onnx.TensorProto.UINT8, numpy_helper.from_array
    matmul = helper.make_graph(
        [helper.make_node("MatMulInteger", ["a", "b"], ["c"])], "matmul",
        [helper.make_tensor_value_info("a", uint8, [side, side])],
        [helper.make_tensor_value_info("c", onnx.TensorProto.INT32, [side, side])],
        [scalar(rng.integers(-127, 127, (side, side), dtype=np.int8), "b")])
    shape = [4, channels, pixels, pixels]
    constants = [scalar(np.float32(0.02), "xs"), scalar(np.uint8(0), "xz"), scalar(np.float32(0.01), "ws"),
                 scalar(np.int8(0), "wz"), scalar(np.float32(0.05), "ys"), scalar(np.uint8(0), "yz"),
                 scalar(rng.integers(-127, 127, (channels, channels, 3, 3), dtype=np.int8), "w")]
    conv = helper.make_graph(
        [helper.make_node("QLinearConv", ["x", "xs", "xz", "w", "ws", "wz", "ys", "yz"], ["y"], pads=[1, 1, 1, 1])],
        "conv", [helper.make_tensor_value_info("x", uint8, shape)], [helper.make_tensor_value_info("y", uint8, shape)],
        constants)
    opset = [helper.make_opsetid("", 18)]
    return {
        "MatMulInteger": _timed(helper.make_model(matmul, opset_imports=opset),
                                {"a": rng.integers(0, 255, (side, side), dtype=np.uint8)}, side ** 3, runs, threads),
        "QLinearConv": _timed(helper.make_model(conv, opset_imports=opset),
                              {"x": rng.integers(0, 64, shape, dtype=np.uint8)},
                              int(np.prod(shape)) * channels * 9, runs, threads),
    }


def profile(bundle: Path, steps: int, threads: int) -> dict:
    from runtime import int8_kernels
    from runtime.manifest import verify_bundle
    from runtime.sessions import open_sessions, session_options
    from runtime.settings import InferenceConfig

    manifest = verify_bundle(bundle)
    if "encoder" not in manifest.graphs:
        raise UserError(f"{bundle} has no encoder graph: profile a ResNet18 or DINOv2 bundle")
    with tempfile.TemporaryDirectory(prefix="lm-profile-") as tmp:
        config = InferenceConfig(threads=threads)
        session = open_sessions(bundle, manifest, ("encoder",), config)["encoder"]
        height, width = manifest.image_size
        views = np.random.default_rng(0).integers(0, 255, (len(manifest.views), height, width, 3), dtype=np.uint8)
        input_name = session.get_inputs()[0].name
        for _ in range(3):
            session.run(None, {input_name: views})
        plain = []
        for _ in range(steps):
            start = time.perf_counter()
            session.run(None, {input_name: views})
            plain.append((time.perf_counter() - start) * 1e3)
        # A second session with the profiler on: its node times, summed over the same number of runs.
        options = session_options(config)
        options.enable_profiling = True
        options.profile_file_prefix = str(Path(tmp) / "profile")
        source: str | bytes = str(bundle / manifest.graphs["encoder"].file)
        if manifest.precision == "int8":
            source, _ = int8_kernels.session_source(Path(source), config.int8_conv, config.int8_gemm_min_depth,
                                                    config.int8_saturation_guard)
        profiled = ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])
        for _ in range(3 + steps):
            profiled.run(None, {input_name: views})
        events = json.loads(Path(profiled.end_profiling()).read_text())
    by_op: dict[str, float] = defaultdict(float)
    by_node: dict[str, float] = defaultdict(float)
    runs = [e for e in events if e.get("cat") == "Session" and e.get("name") == "model_run"]
    skip_before = runs[3]["ts"] if len(runs) > 3 else 0  # the warm-up runs
    for event in events:
        if event.get("cat") != "Node" or not event.get("name", "").endswith("_kernel_time") or event["ts"] < skip_before:
            continue
        op = event.get("args", {}).get("op_name", "?")
        by_op[op] += event["dur"] / 1e3 / steps
        by_node[event["name"][:-len("_kernel_time")]] += event["dur"] / 1e3 / steps
    int8, total = int8_macs(bundle / manifest.graphs["encoder"].file, len(manifest.views), manifest.image_size)
    throughputs = int8_throughputs(threads=threads)
    throughput = max(throughputs.values())
    return {
        "bundle": str(bundle), "precision": manifest.precision, "views": len(manifest.views),
        "image_size": list(manifest.image_size), "steps": steps,
        "encoder_ms_p50": float(np.median(plain)), "encoder_ms_p99": float(np.percentile(plain, 99)),
        "node_ms_by_op": dict(sorted(by_op.items(), key=lambda kv: -kv[1])),
        "top_nodes_ms": dict(sorted(by_node.items(), key=lambda kv: -kv[1])[:12]),
        "int8_macs": int8, "conv_macs": total, "int8_macs_per_s": throughput,
        "int8_macs_per_s_by_kernel": throughputs,
        "floor_ms": int8 / throughput * 1e3,
    }


def format_profile(result: dict) -> str:
    lines = [f"{result['bundle']} ({result['precision']}, {result['views']} views at "
             f"{result['image_size'][0]}x{result['image_size'][1]}): encoder p50 {result['encoder_ms_p50']:.1f} ms, "
             f"p99 {result['encoder_ms_p99']:.1f} ms over {result['steps']} runs",
             "node time by operator (ms a run, onnxruntime's profiler):"]
    lines += [f"  {op:<24}{ms:8.2f}" for op, ms in result["node_ms_by_op"].items()]
    lines.append("costliest nodes (ms a run):")
    lines += [f"  {node:<48}{ms:8.2f}" for node, ms in result["top_nodes_ms"].items()]
    rates = ", ".join(f"{kernel} {rate / 1e9:.0f} G/s" for kernel, rate in result["int8_macs_per_s_by_kernel"].items())
    ratio = result["encoder_ms_p50"] / max(result["floor_ms"], 1e-9)
    where = f"{ratio:.1f}x the floor" if ratio >= 1 else \
        f"below it ({ratio:.2f}x): the step's convolutions run faster than these measures of the CPU's rate"
    lines.append(f"int8 multiply-accumulates a step: {result['int8_macs'] / 1e9:.2f} G of {result['conv_macs'] / 1e9:.2f} G "
                 f"in convolutions; this CPU's uint8 x int8 kernels: {rates}; floor at the best "
                 f"{result['floor_ms']:.1f} ms; the encoder runs at {where}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.int8_profile", description=__doc__.splitlines()[0])
    parser.add_argument("bundle", help="a bundle from lm-export (int8 for the floor to mean much)")
    parser.add_argument("--steps", type=int, default=30, help="profiled runs after 3 of warm-up (default 30)")
    parser.add_argument("--threads", type=int, default=0, help="onnxruntime threads (default: its choice)")
    parser.add_argument("--json", metavar="FILE", help="also write the figures here")
    args = parser.parse_args(argv)

    def run() -> int:
        if args.steps < 1:
            raise UserError(f"--steps {args.steps}: at least 1")
        result = profile(Path(args.bundle), args.steps, args.threads)
        print(format_profile(result))
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        return 0

    return run_reporting_errors("bench.int8_profile", run)


if __name__ == "__main__":
    sys.exit(main())
