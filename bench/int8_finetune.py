"""int8 agreement with fp32, weights as rounded against weights fine-tuned (export.finetune), on
more held-out samples than lm-export's check has.

    python -m bench.int8_finetune CKPT DATA [--samples 1200] [--train 300] [--calibrate 40]
        [--method percentile] [--epochs 2] [--lr 3e-7]

Reads ``--samples`` samples of DATA (recorded episodes or images, as lm-export does), takes the
even ones for calibration (the first ``--calibrate``) and fine-tuning (the first ``--train``) and
steps the odd ones through the fp32 and both int8 encoders with the fp32 head, as lm-export's
check does. Prints the all-three and per-head agreement and the median largest |logit change|.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from export import quantize
    from export.calibration import Frames, load_frames
    from export.finetune import finetune_int8_encoder
    from export.graphs import export_encoder, export_head
    from export.sessions import check_session
    from export.settings import ExportConfig
    from policy.checkpoint import load_checkpoint

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("data")
    parser.add_argument("--samples", type=int, default=1200)
    parser.add_argument("--train", type=int, default=300)
    parser.add_argument("--calibrate", type=int, default=40)
    parser.add_argument("--method", default="percentile")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--lr", type=float, default=3e-7)
    args = parser.parse_args()

    policy, config = load_checkpoint(args.checkpoint)
    frames = load_frames(args.data, tuple(config.views), tuple(config.image_size), args.samples)
    even, odd = (Frames(frames.views[k::2], frames.goals[k::2], frames.source) for k in (0, 1))
    first = lambda f, n: Frames(f.views[:n], f.goals[:n], f.source)  # noqa: E731
    settings = dataclasses.replace(ExportConfig().quantization, finetune_epochs=args.epochs, finetune_lr=args.lr)
    with tempfile.TemporaryDirectory(prefix="lm-bench-ft-") as tmp:
        work = Path(tmp)
        fp32, head = export_encoder(policy, work / "encoder.onnx", 18), export_head(policy, work / "head.onnx", 18)
        rounded, tuned = work / "rounded.onnx", work / "tuned.onnx"
        quantize.quantize_static_encoder(fp32, rounded, first(even, args.calibrate), args.method, settings.batch,
                                         settings.percentile)
        tuned.write_bytes(rounded.read_bytes())
        began = time.monotonic()
        result = finetune_int8_encoder(tuned, fp32, policy, first(even, args.train), settings, print)
        print(f"{result.summary()} ({time.monotonic() - began:.0f} s)")
        reference = quantize.SessionBundle(check_session(fp32, 0), check_session(head, 0), config.token_shape)
        for name, graph in (("as rounded", rounded), ("fine-tuned", tuned)):
            low = quantize.SessionBundle(check_session(graph, 0, int8=True), reference.head, config.token_shape)
            compared = quantize.compare(reference, low, odd)
            heads = " ".join(f"{h} {a:.1%}" for h, a in zip(("x", "y", "yaw"), compared.agree.mean(0)))
            print(f"int8 {name}: all three {compared.agree.all(1).mean():.1%} ({heads}) on {len(odd)} held-out samples, "
                  f"median |logit change| {np.median(compared.logit_diff):.3f}, feature cosine min "
                  f"{compared.cosines.min():.4f}", flush=True)


if __name__ == "__main__":
    main()
