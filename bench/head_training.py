"""How fast the head learns on frozen-encoder features: pooling and token statistics, side by side.

    python -m bench.head_training DATA --cache FILE [--image-size 128x128] [--stride 4] [--epochs 3]

DATA is a directory of MCAP episodes from ``lm-collect``; the frozen features are computed once
into FILE (or read from it) and shared by every variant, so the variants differ only in the
head: the thesis' panorama pooling on raw tokens, panorama pooling on standardised tokens, and
per-view pooling on standardised tokens. Each trains with the thesis' settings (Adam 1e-4,
batch 8) from the same seed and prints held-out all-three accuracy per epoch and seconds per epoch.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

from configs.loader import parse_image_size
from policy.config import PolicyConfig
from policy.train import load_episodes, train

VARIANTS = (
    ("panorama pooling, raw tokens (thesis)", "panorama", False),
    ("panorama pooling, standardised tokens", "panorama", True),
    ("per-view pooling, standardised tokens", "view", True),
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--cache", required=True, help="feature cache file (written on the first run)")
    parser.add_argument("--image-size", default="128x128")
    parser.add_argument("--stride", type=int, default=4)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(torch.get_num_threads())
    size = parse_image_size(args.image_size)
    began = time.monotonic()
    data = load_episodes([Path(args.data)], PolicyConfig().views, size, args.stride)
    print(f"{len(data.labels)} samples from {len(set(data.episode.tolist()))} episodes, "
          f"loaded in {time.monotonic() - began:.0f} s", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for title, pooling, normalise in VARIANTS:
            config = PolicyConfig(image_size=size, pooling=pooling)
            began = time.monotonic()
            result = train(data, config, args.epochs, 8, 1e-4, 0.1, args.seed, False, Path(tmp) / "p.pt",
                           log=lambda text: None, cache=Path(args.cache), normalise_tokens=normalise)
            seconds = (time.monotonic() - began) / args.epochs
            accuracies = [h["held_out_all_three"] for h in result["history"]]
            rows.append((title, accuracies, seconds))
            print(f"{title:40s} held-out all three by epoch: {' '.join(f'{a:.3f}' for a in accuracies)}"
                  f"  ({seconds:.0f} s/epoch incl. cache read)", flush=True)
    chance = (data.labels == 1).all(1).mean()
    print(f"(always predicting [1, 1, 1] would score {chance:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
