"""``lm-run``: run a model bundle on a robot (the runtime lands with the runtime issue)."""

from __future__ import annotations

import sys

USAGE = """usage: lm-run --mock | --robot spot --hostname HOST [--model BUNDLE]

Runs a model bundle written by lm-export in a fixed-rate control loop with onnxruntime.
This build only has the exporter: export a checkpoint with `lm-export CKPT -o BUNDLE`."""


def main(argv: list[str] | None = None) -> int:
    print(USAGE, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
