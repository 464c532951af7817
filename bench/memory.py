"""Peak memory (RSS) of the robot-side runtime against torch stepping the same ResNet18 policy.

    python -m bench.memory [--model BUNDLE] [--checkpoint CKPT] [--steps 50]

Three processes, each measured by its own peak RSS (``getrusage``):
1. ``lm-run --mock`` with the bundle (runtime + Zenoh driver + onnxruntime sessions; the mock
   robot is another process and not counted): the figure the robot's computer must spare.
2. The bundle alone in onnxruntime (``runtime.policy.Policy``), stepping the same number of times.
3. torch eager stepping the policy with the goal cached (the authors' stack, without their
   re-encoding), from the checkpoint or builtin:resnet18-random's seeded random weights.
Without --model it uses builtin:resnet18-random (random ResNet18-uni, 224x224).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ORT_STEPS = """
import sys, numpy as np
from runtime.policy import Policy
from runtime.report import max_rss_mb
policy = Policy.load(sys.argv[1])
h, w = policy.image_size
rng = np.random.default_rng(0)
frames = lambda: {v: rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for v in policy.views}
policy.set_goal(frames())
for _ in range(int(sys.argv[2])):
    policy.step(frames())
print(max_rss_mb())
"""

TORCH_STEPS = """
import sys, torch
from policy import PolicyConfig, build_policy
from policy.checkpoint import load_checkpoint
from runtime.report import max_rss_mb
from export.default_bundle import SEED
if sys.argv[1]:
    policy, config = load_checkpoint(sys.argv[1])
else:
    torch.manual_seed(SEED)
    config = PolicyConfig()
    policy = build_policy(config)
policy.eval()
views = lambda: torch.rand(1, len(config.views), 3, *config.image_size)
with torch.inference_mode():
    goal = policy.encode(views())
    for _ in range(int(sys.argv[2])):
        policy.head(policy.encode(views()), goal)
print(max_rss_mb())
"""


def python(code: str, *args: str) -> float:
    result = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, check=True)
    return float(result.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="bundle (default: builtin:resnet18-random, exported on first use)")
    parser.add_argument("--checkpoint", default="", help="checkpoint of the same policy for the torch figure")
    parser.add_argument("--steps", type=int, default=50)
    args = parser.parse_args()
    if args.model is None:
        from runtime.default_model import random_resnet_bundle

        args.model = str(random_resnet_bundle())
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        subprocess.run([sys.executable, "-m", "runtime.cli", "--mock", "--model", args.model, "--steps", str(args.steps),
                        "--report", str(report), "--set", "zenoh.robot=bench/memory"],
                       cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        lm_run = json.loads(report.read_text())["max_rss_mb"]
    figures = {
        "lm-run --mock (runtime + driver + bundle)": lm_run,
        "bundle alone in onnxruntime": python(ORT_STEPS, args.model, str(args.steps)),
        "torch eager, goal cached": python(TORCH_STEPS, args.checkpoint, str(args.steps)),
    }
    print(f"peak RSS after {args.steps} steps of {args.model}:")
    for name, value in figures.items():
        print(f"  {name:<44} {value:7.0f} MB")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
