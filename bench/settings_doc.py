"""``python -m bench.settings_doc --out docs/settings.md``: every tool's settings table, from the schemas.

The rules live on the settings dataclasses (``configs/schema.py``); this only lists the trees, which
sit in layers above ``configs``. tests/configs/test_schema.py checks the page is current.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from configs.schema import markdown


def trees() -> list[tuple[str, type]]:
    """Every tool's settings tree, in the order the page lists them."""
    from export.settings import ExportConfig
    from sim.settings import SimConfig
    from training.settings import TrainConfig

    return [("lm-run and lm-mock-robot (configs/runtime.yaml); lm-eval and lm-collect add configs/sim.yaml", SimConfig),
            ("lm-export (configs/export.yaml)", ExportConfig), ("lm-train (configs/train.yaml)", TrainConfig)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.settings_doc", description=__doc__.splitlines()[0])
    parser.add_argument("--out", metavar="FILE", help="write the page here (default: standard output)")
    args = parser.parse_args(argv)
    page = markdown(trees())
    if args.out:
        Path(args.out).write_text(page)
    else:
        print(page, end="")


if __name__ == "__main__":
    main()
