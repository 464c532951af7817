"""Make the bundle shipped in the package (``runtime/bundled/object-centric``) from its checkpoints.

    python -m export.ship --head tests/data/object-centric-head.pt --recipe HEAD.json \\
        --segmenter tests/data/segmenter.pt --commit COMMIT -o runtime/bundled/object-centric

It is ``lm-export HEAD.pt --segmenter SEG.pt`` with provenance a user can follow back: the
manifest's ``source`` names the checkpoints by their place in the repository and their sha256s,
the ``lm-train`` command and settings that made the head (from its ``.json`` beside it), its
held-out figures, and the commit the recipe ran at, so that ``tests/runtime/test_shipped_bundle.py``
can check that the shipped files, the checkpoints and today's recipe still agree
(docs/shipped-bundle.md). The graphs are byte-for-byte what ``lm-export`` writes with the int8
segmenter not tried (its gate times the CPU it runs on), on any machine with the same torch.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from configs.errors import UserError, add_debug_flag, run_reporting_errors
from runtime.manifest import MANIFEST_NAME, sha256_file

ROOT = Path(__file__).resolve().parents[1]
#: The head's recipe, as ``lm-train`` runs it for the shipped bundle.
HEAD_RECIPE = "lm-train --recipe object-centric --set recipe.hidden_dim=512 --set recipe.decoder_layers=4 -o HEAD.pt"
#: The segmenter's recipe (run 3 of docs/results/2026-12-18-segmenter.md) and the commit it ran at.
SEGMENTER_RECIPE = "lm-train --recipe segmenter -o SEG.pt"
SEGMENTER_COMMIT = "f9b6bdc"


def repository_path(path: Path) -> str:
    """``path`` relative to the repository when it lies inside it (no machine's own paths shipped)."""
    resolved = path.resolve()
    return str(resolved.relative_to(ROOT)) if resolved.is_relative_to(ROOT) else resolved.name


def recipe_overrides(command: str) -> list[str]:
    """The ``--set key=value`` overrides of a recorded ``lm-train`` command."""
    return re.findall(r"--set (\S+)", command)


def provenance(head: Path, history: dict, segmenter: Path, commit: str) -> dict:
    selected = history["history"][history["selected_round"]]
    return {
        "checkpoint": repository_path(head), "sha256": sha256_file(head),
        "recipe": {"command": HEAD_RECIPE, "commit": commit, "settings": history["settings"],
                   "selected_round": history["selected_round"],
                   "held_out": {k: v for k, v in selected.items() if k.startswith("held_out")},
                   "wall_time_s": history["wall_time_s"]},
        "segmenter": {"checkpoint": repository_path(segmenter), "sha256": sha256_file(segmenter),
                      "recipe": {"command": SEGMENTER_RECIPE, "commit": SEGMENTER_COMMIT}},
    }


def ship(head: Path, history_file: Path, segmenter: Path, commit: str, out: Path, quiet: bool = False) -> dict:
    from export.cli import main as lm_export

    if not re.fullmatch(r"[0-9a-f]{7,40}", commit):
        raise UserError(f"--commit {commit!r} is not a git commit id (7-40 hex digits)")
    history = json.loads(history_file.read_text())
    if history.get("recipe") != "object-centric":
        raise UserError(f"{history_file} is not lm-train --recipe object-centric's record")
    # fp32 only: the int8 gate times both on the exporting machine, so its choice would depend on the CPU.
    code = lm_export([str(head), "--segmenter", str(segmenter), "-o", str(out), "--set", "segmenter.try_int8=false",
                      *(["-q"] if quiet else [])])
    if code != 0:
        raise UserError(f"lm-export failed (exit {code}): see above")
    manifest_path = out / MANIFEST_NAME
    manifest = json.loads(manifest_path.read_text())
    manifest["source"] = provenance(head, history, segmenter, commit)
    manifest["segmenter"]["source"] = manifest["source"]["segmenter"]
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m export.ship", description=__doc__.splitlines()[0])
    parser.add_argument("--head", type=Path, required=True, help="the head's checkpoint (lm-train --recipe object-centric)")
    parser.add_argument("--recipe", type=Path, help="lm-train's record beside it (default: HEAD with .json)")
    parser.add_argument("--segmenter", type=Path, required=True, help="the segmenter's checkpoint")
    parser.add_argument("--commit", required=True, help="the commit the head's recipe ran at")
    parser.add_argument("-o", "--output", type=Path, default=ROOT / "runtime" / "bundled" / "object-centric")
    parser.add_argument("-q", "--quiet", action="store_true")
    add_debug_flag(parser)
    args = parser.parse_args(argv)

    def action() -> int:
        manifest = ship(args.head, args.recipe or args.head.with_suffix(".json"), args.segmenter, args.commit,
                        args.output, args.quiet)
        size = sum(p.stat().st_size for p in args.output.iterdir())
        print(f"shipped {args.output}: {size / 1e6:.2f} MB, head {manifest['source']['sha256'][:12]}, "
              f"segmenter {manifest['source']['segmenter']['sha256'][:12]}")
        return 0

    return run_reporting_errors("export.ship", action, debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
