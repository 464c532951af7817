"""``builtin:resnet18-random``: a seeded, randomly initialised ResNet18-uni at 224x224.

It is untrained: good for measuring latency and exercising the loop, not for navigating.
``lm-run`` exports it on first use by running this module in a subprocess, so the runtime
process itself never imports torch.
"""

from __future__ import annotations

import sys
from pathlib import Path

from export.bundle import export_bundle
from export.progress import Progress
from configs.errors import UserError

SEED = 0


def build_default_bundle(out_dir: str | Path, quiet: bool = False) -> Path:
    import torch

    from policy import PolicyConfig, build_policy

    torch.manual_seed(SEED)
    policy = build_policy(PolicyConfig()).eval()
    export_bundle(policy, out_dir, source={"checkpoint": f"builtin:resnet18-random: random ResNet18-uni, seed {SEED}"},
                  progress=Progress(quiet=quiet))
    return Path(out_dir)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m export.default_bundle OUT_DIR", file=sys.stderr)
        return 2
    try:
        build_default_bundle(argv[0])
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
