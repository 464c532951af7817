"""int8 agreement with fp32 and the share of steps that fall back to fp32, for several fallback margins.

    python -m bench.fallback_margin CKPT [--frames DATA] [--world map2] [--calibration-world map1] [--samples 500]
        [--calibrate-every 5] [--method percentile] [--margins 0.05,0.1,0.2,0.3]

Reads ``--samples`` frame sets (recorded episodes or images, as lm-export does), calibrates a
static-int8 encoder on every ``--calibrate-every``-th one (weights as rounded) and steps the others
through the fp32 and int8 encoders with the fp32 head. Without ``--frames`` it renders, as lm-bench
does: the calibrating sets of ``--calibration-world`` (map1, a training world), the stepped ones of
``--world``, at each world's own grid's starts and on the way to the goal. For each margin it prints the all-three
agreement of the bundle as it would step with ``quantization.fallback_margin`` at that margin
(fp32 where the int8 decision's margin is below it) and the share of steps that fell back, so a
lab can pick its margin on frames of its own robot. Also the fp32 margins' low percentiles: the
near ties that no int8 encoder keeps.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> None:
    from export import quantize
    from bench.lm_bench import calibration_renders, render_samples
    from export.calibration import Frames, load_frames, prepare
    from export.graphs import export_encoder, export_head
    from export.sessions import check_session
    from export.settings import ExportConfig
    from policy.checkpoint import load_checkpoint
    from runtime.policy import decision_margin

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--frames", metavar="DATA")
    parser.add_argument("--world", default="map2")
    parser.add_argument("--calibration-world", default="map1")
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--calibrate-every", type=int, default=5)
    parser.add_argument("--method", default="percentile")
    parser.add_argument("--margins", default="0.05,0.1,0.2,0.3")
    args = parser.parse_args(argv)

    began = time.monotonic()
    policy, config = load_checkpoint(args.checkpoint)
    views = tuple(config.views)
    size = tuple(config.image_size)
    if args.frames:
        frames = load_frames(args.frames, views, size, args.samples)
        calibrating = np.zeros(len(frames), bool)
        calibrating[::args.calibrate_every] = True
        pick = lambda mask: Frames(frames.views[mask], frames.goals[mask], frames.source)  # noqa: E731
        calibration, stepped = pick(calibrating), pick(~calibrating)
    else:  # calibrated on a training world, as lm-bench does: no statistics from an evaluation world
        count = -(-args.samples // args.calibrate_every)
        renders, source = calibration_renders(args.calibration_world, count, views)
        calibration = prepare(renders, views, size, source)
        renders, source = render_samples(args.world, args.samples - count, views)
        stepped = prepare(renders, views, size, source)
    settings = ExportConfig().quantization
    with tempfile.TemporaryDirectory(prefix="lm-bench-margin-") as tmp:
        work = Path(tmp)
        fp32, head = export_encoder(policy, work / "encoder.onnx", 18), export_head(policy, work / "head.onnx", 18)
        int8 = work / "encoder.int8.onnx"
        quantize.quantize_static_encoder(fp32, int8, calibration, args.method, settings.batch, settings.percentile,
                                         settings.chunk_images)
        reference = quantize.SessionBundle(check_session(fp32, 0), check_session(head, 0), config.token_shape)
        low = quantize.SessionBundle(check_session(int8, 0, int8=True), reference.head, config.token_shape)
        agree, margins32, margins8 = [], [], []
        goals: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}  # a goal is encoded once
        for current, goal in zip(stepped.views, stepped.goals):
            key = goal.tobytes()
            if key not in goals:
                goals[key] = (reference.encode(goal), low.encode(goal))
            goal32, goal8 = goals[key]
            logits32 = reference.logits(reference.encode(current), goal32)
            logits8 = low.logits(low.encode(current), goal8)
            agree.append(bool((logits32.argmax(-1) == logits8.argmax(-1)).all()))
            margins32.append(float(decision_margin(logits32)))
            margins8.append(float(decision_margin(logits8)))
    agree, margins32, margins8 = np.asarray(agree), np.asarray(margins32), np.asarray(margins8)
    print(f"{len(stepped)} stepped samples of {stepped.source}, int8 ({args.method}, weights as rounded) calibrated on "
          f"{len(calibration)} of {calibration.source}; {time.monotonic() - began:.0f} s")
    print(f"int8 alone: all-three agreement {agree.mean():.1%}; fp32 decision margin percentiles 1/2/5%: "
          + " / ".join(f"{np.percentile(margins32, q):.3f}" for q in (1, 2, 5)))
    for margin in (float(m) for m in args.margins.split(",")):
        fell_back = margins8 < margin
        print(f"fallback_margin {margin:g}: all-three agreement {(agree | fell_back).mean():.1%}, "
              f"fp32 steps {fell_back.mean():.1%}")


if __name__ == "__main__":
    from configs.errors import run_reporting_errors

    raise SystemExit(run_reporting_errors("bench.fallback_margin", lambda: main() or 0))
