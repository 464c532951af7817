"""Closed-loop latency of ``lm-run --mock`` (default: ``builtin:resnet18-random``, ResNet18-uni at 224x224).

    python -m bench.loop_latency [--steps 300] [--rate 5] [--json out.json] [-- extra lm-run args]

Runs the runtime and ``lm-mock-robot`` (two processes, real Zenoh on loopback, on the same
machine, so the mock's rendering competes for the same cores) and prints the figures the runtime
issue asks for: total p50/p99, frame_age p99, deadline misses, the bare infer time of the same
run, and the loop's overhead (total minus infer) at p99.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--rate", type=float, default=5.0)
    parser.add_argument("--json", type=Path, help="also write lm-run's report here")
    args, extra = parser.parse_known_args()
    with tempfile.TemporaryDirectory() as tmp:
        report_path = Path(tmp) / "report.json"
        extra = [a for a in extra if a != "--"]
        model = [] if "--model" in extra else ["--model", "builtin:resnet18-random"]  # a random policy never stops early
        command = [sys.executable, "-m", "runtime.cli", "--mock", *model, "--steps", str(args.steps), "--rate", str(args.rate),
                   "--report", str(report_path), "--quiet", *extra]
        result = subprocess.run(command, cwd=ROOT)
        if result.returncode != 0 or not report_path.is_file():
            print(f"lm-run failed with exit code {result.returncode}", file=sys.stderr)
            return 1
        report = json.loads(report_path.read_text())
        if args.json:
            args.json.write_text(json.dumps(report, indent=2) + "\n")
    lat = report["latency_ms"]
    print()
    print(f"command: {' '.join(command[1:])}")
    print(f"{report['steps']} steps at {report['loop_hz']:.2f} Hz (asked {args.rate:g} Hz), provider {report['provider']}")
    print(f"total      p50 {lat['total']['p50']:6.1f} ms   p99 {lat['total']['p99']:6.1f} ms")
    print(f"infer      p50 {lat['infer']['p50']:6.1f} ms   p99 {lat['infer']['p99']:6.1f} ms")
    print(f"frame_age  p50 {lat['frame_age']['p50']:6.1f} ms   p99 {lat['frame_age']['p99']:6.1f} ms")
    print(f"overhead (total - infer) p50 {report['loop_overhead_ms']['p50']:.1f} ms, p99 {report['loop_overhead_ms']['p99']:.1f} ms")
    print(f"deadline misses {report['deadline_misses']}, safety stops {report['safety_stops'] or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
