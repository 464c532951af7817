"""Small random-weight SAM2, Grounding DINO and OWLv2 directories, for running the Grounded SAM2
pipeline end to end where the released weights are not on disk.

    python -m bench.random_grounding_models --out models/random --sam2-side 256

writes ``sam2/`` (the hiera structure, 16-d stem, at SAM2 input ``--sam2-side``),
``grounding-dino/`` (Swin + BERT, under 1 M parameters, with a BERT ``vocab.txt``) and
``owlv2/`` (CLIP towers at 64x64, with a CLIP tokenizer), each saved with ``save_pretrained`` so
that ``lm-train --sam2-dir`` and ``lm-export --sam2-dir/--detector-dir`` load them like the real
ones. Random detectors find nothing meaningful: they exercise the pipeline and its timing; the
evaluation of the head runs on oracle masks (``grounding.source=oracle``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from policy.small_models import grounding_dino_config, owlv2_config, sam2_config, write_bert_vocab, write_clip_tokenizer


def main() -> None:
    from policy.grounding_dino import load_grounding_dino
    from policy.owlv2 import load_owlv2
    from policy.sam2 import load_sam2

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="models/random")
    parser.add_argument("--sam2-side", type=int, default=256, help="SAM2 input side (multiple of 64; released: 1024)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = Path(args.out)
    torch.manual_seed(args.seed)
    load_sam2(config=sam2_config(args.sam2_side)).save_pretrained(out / "sam2")
    load_grounding_dino(config=grounding_dino_config()).save_pretrained(out / "grounding-dino")
    write_bert_vocab(out / "grounding-dino" / "vocab.txt")
    load_owlv2(config=owlv2_config(write_clip_tokenizer(out / "owlv2"))).save_pretrained(out / "owlv2")
    print(f"wrote {out}/sam2 ({args.sam2_side}x{args.sam2_side}), {out}/grounding-dino, {out}/owlv2 (random weights)")


if __name__ == "__main__":
    main()
