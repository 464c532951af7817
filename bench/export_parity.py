"""Policy step latency: torch eager (goal re-encoded / cached) against the ONNX bundle, one run.

    python -m bench.export_parity [--runs 10] [--sizes 224x224 480x640] [--json out.json]

For ResNet18-uni with random weights, each step sees 4 current views. "torch, goal re-encoded"
is how the thesis authors' runtime works (goal views through the encoder every step); "torch,
goal cached" encodes the goal once; "bundle fp32" is encoder.onnx on the current views plus
head.onnx with cached goal tokens, as the lastmeter runtime runs it. Medians after warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import multiprocessing

import numpy as np
import onnxruntime as ort


def timed(fn, runs: int, warmup: int = 2) -> tuple[float, float]:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1e3)
    return statistics.median(samples), max(samples)


def bundle_step_ms(bundle: Path, current_u8: np.ndarray, goal_u8: np.ndarray, runs: int, threads: int):
    """The bundle's step in a process without torch, as on the robot (torch's idle OpenMP
    threads would otherwise spin on the same two cores)."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Two sessions alternate every step: spinning worker threads of the idle one would steal
    # the two cores from the busy one (measured here: 138 ms with spinning, 80 ms without).
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    encoder = ort.InferenceSession(str(bundle / "encoder.onnx"), options, providers=["CPUExecutionProvider"])
    head = ort.InferenceSession(str(bundle / "head.onnx"), options, providers=["CPUExecutionProvider"])
    token_shape = json.loads((bundle / "manifest.json").read_text())["tokens"]["shape"]
    ort_goal = encoder.run(None, {"views": goal_u8})[0].reshape(1, *token_shape)

    def bundle_step():
        tokens = encoder.run(None, {"views": current_u8})[0].reshape(1, *token_shape)
        return head.run(None, {"current_tokens": tokens, "goal_tokens": ort_goal})[0]

    return timed(bundle_step, runs), bundle_step()


def bench_size(size: tuple[int, int], runs: int, threads: int, workdir: Path) -> dict:
    import torch

    from export.bundle import export_bundle
    from policy import PolicyConfig, build_policy

    torch.manual_seed(0)
    policy = build_policy(PolicyConfig(image_size=size)).eval()
    rng = np.random.default_rng(0)
    current_u8 = rng.integers(0, 256, (4, *size, 3), dtype=np.uint8)
    goal_u8 = rng.integers(0, 256, (4, *size, 3), dtype=np.uint8)

    def to_torch(views: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(views).permute(0, 3, 1, 2).float().div(255).unsqueeze(0)

    current, goal = to_torch(current_u8), to_torch(goal_u8)
    with torch.no_grad():
        goal_tokens = policy.encode(goal)

        def torch_reencode():
            return policy(current, goal)

        def torch_cached():
            return policy.head(policy.encode(current), goal_tokens)

        reencode = timed(torch_reencode, runs)
        cached = timed(torch_cached, runs)
        expected = torch_cached().numpy()

    bundle = workdir / f"resnet18-uni-{size[0]}x{size[1]}"
    export_bundle(policy, bundle)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        onnx_fp32, logits = pool.apply(bundle_step_ms, (bundle, current_u8, goal_u8, runs, threads))
    diff = float(np.max(np.abs(logits - expected)))
    return {
        "size": f"{size[0]}x{size[1]}",
        "torch_goal_reencoded_ms": reencode[0],
        "torch_goal_cached_ms": cached[0],
        "bundle_fp32_ms": onnx_fp32[0],
        "speedup_vs_reencoded": reencode[0] / onnx_fp32[0],
        "max_abs_logit_diff": diff,
        "runs": runs,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--sizes", nargs="+", default=["224x224", "480x640"])
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="onnxruntime intra-op threads")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = parser.parse_args()
    from configs.loader import parse_image_size

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for text in args.sizes:
            rows.append(bench_size(parse_image_size(text), args.runs, args.threads, Path(tmp)))
    import torch

    print(f"ResNet18-uni, 4 views, batch 1, median of {args.runs} runs, torch threads {torch.get_num_threads()}, "
          f"onnxruntime threads {args.threads}")
    print(f"{'input':>9} | {'torch, goal re-encoded':>22} | {'torch, goal cached':>18} | {'bundle fp32':>11} | "
          f"{'speed-up':>8} | max |dlogit|")
    for row in rows:
        print(f"{row['size']:>9} | {row['torch_goal_reencoded_ms']:19.1f} ms | {row['torch_goal_cached_ms']:15.1f} ms | "
              f"{row['bundle_fp32_ms']:8.1f} ms | {row['speedup_vs_reencoded']:7.1f}x | {row['max_abs_logit_diff']:.1e}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
