"""Grounded SAM2 per stage: the bundle on onnxruntime against the same pipeline in torch eager, one run.

    python -m bench.grounded_stages [--runs 5] [--views 1] [--detector owlv2] [--json out.json]

Builds the released architectures with random weights (Grounding DINO tiny: Swin-T + BERT-base,
or OWLv2 base patch16 at 960x960 with ``--detector owlv2``; SAM2 hiera-tiny; the gsam2-head
policy), exports them into one bundle with ``export_bundle`` at
the default sizes (detector 480x640, prompt of 32 tokens, SAM2 1024x1024, 16x16 grid), and times
each stage on ``--views`` views at a time: detector, SAM2 encoder, SAM2 decoder (one box per view),
object-centric pooling (numpy, shared by both) and the head. Medians and p90 after one warm-up.
Random weights do not change the cost; they only make the boxes meaningless.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def timed(fn, runs: int) -> dict[str, float]:
    fn()  # warm-up
    samples = []
    for _ in range(runs):
        began = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - began) * 1e3)
    samples.sort()
    return {"p50": statistics.median(samples), "p90": samples[min(len(samples) - 1, int(0.9 * len(samples)))]}


def bert_vocab(path: Path) -> Path:
    """A 30,522-entry vocab.txt with BERT's special ids, standing in for the released file."""
    tokens = [f"[unused{i}]" for i in range(30522)]
    for index, token in {0: "[PAD]", 100: "[UNK]", 101: "[CLS]", 102: "[SEP]", 103: "[MASK]", 1012: ".", 1029: "?",
                         2665: "green", 3242: "chair"}.items():
        tokens[index] = token
    path.write_text("\n".join(tokens) + "\n")
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--views", type=int, default=1)
    parser.add_argument("--detector", choices=["grounding-dino", "owlv2"], default="grounding-dino")
    parser.add_argument("--json")
    args = parser.parse_args()

    import onnxruntime as ort
    from transformers import GroundingDinoConfig, Sam2Config

    from export.bundle import export_bundle
    from export.settings import ExportConfig
    from policy import PolicyConfig, build_policy
    from policy.grounding_dino import GroundingDinoGraph, exportable_grounding_dino, load_grounding_dino
    from policy.sam2 import Sam2DecoderGraph, Sam2EncoderGraph, load_sam2
    from runtime.grounded.detector import load_tokenizer, tokenize_prompt
    from runtime.grounded.features import object_features

    torch.manual_seed(0)
    owl = args.detector == "owlv2"
    if owl:
        from transformers import Owlv2Config

        from policy.owlv2 import Owlv2ImageGraph, Owlv2TextGraph, load_owlv2
        from policy.small_models import write_clip_tokenizer
        from runtime.grounded.owlv2 import letterbox, load_json_tokenizer, tokenize_query

        detector = load_owlv2(config=Owlv2Config())
    else:
        detector = load_grounding_dino(config=GroundingDinoConfig())
    sam2 = load_sam2(config=Sam2Config())
    policy = build_policy(PolicyConfig(encoder="gsam2-head", detector=args.detector)).eval()
    settings = ExportConfig()
    height, width = settings.grounding.detector_size
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        began = time.monotonic()
        if owl:
            write_clip_tokenizer(Path(tmp) / "owlv2")  # a small CLIP vocabulary: the cost does not depend on it
        manifest = export_bundle(policy, Path(tmp) / "bundle", settings, sam2=sam2, detector=detector,
                                 detector_vocab=None if owl else bert_vocab(Path(tmp) / "vocab.txt"),
                                 detector_dir=Path(tmp) / "owlv2" if owl else None)
        print(f"exported and checked the bundle in {time.monotonic() - began:.0f} s", flush=True)
        bundle = Path(tmp) / "bundle"
        sessions = {name: ort.InferenceSession(str(bundle / spec["file"]), providers=["CPUExecutionProvider"])
                    for name, spec in manifest["graphs"].items()}
        rng = np.random.default_rng(0)
        n = args.views
        det_views = rng.integers(0, 256, size=(n, height, width, 3), dtype=np.uint8)
        grounding = manifest["grounding"]
        if owl:
            det_views = np.stack([letterbox(v, grounding["detector_size"][0]) for v in det_views])
            ids, mask = tokenize_query(load_json_tokenizer(bundle / grounding["tokenizer"]), "green chair",
                                       grounding["text_length"], grounding["pad_id"])
            query = sessions["detector_text"].run(None, {"input_ids": ids, "attention_mask": mask})[0]
            queries = np.repeat(query[None], n, 0)
        else:
            ids, mask = tokenize_prompt(load_tokenizer(bundle / grounding["tokenizer"]), "green chair",
                                        settings.grounding.text_length)
            ids, mask = np.repeat(ids[None], n, 0), np.repeat(mask[None], n, 0)
        sam_views = rng.integers(0, 256, size=(n, 1024, 1024, 3), dtype=np.uint8)
        boxes = np.tile(np.array([[[200.0, 300.0, 700.0, 900.0]]], np.float32), (n, 1, 1))
        feats = sessions["sam2_encoder"].run(None, {"views": sam_views})
        masks = [rng.random((1024, 1024)) > 0.7 for _ in range(n)]
        tokens = rng.normal(size=(1, *manifest["tokens"]["shape"])).astype(np.float32)
        box = np.array([[0.2, 0.3, 0.5, 0.8, 1.0]], np.float32)  # x0, y0, x1, y1 on the grid, found

        enc_graph, dec_graph = Sam2EncoderGraph(sam2), Sam2DecoderGraph(sam2)
        t_feats = [torch.from_numpy(f) for f in feats]
        if owl:
            text_graph, image_graph = Owlv2TextGraph(detector), Owlv2ImageGraph(detector)
            t_ids, t_mask = torch.from_numpy(ids), torch.from_numpy(mask)
            detector_stages = {
                "owl text/prompt": (lambda: sessions["detector_text"].run(None, {"input_ids": ids, "attention_mask": mask}),
                                    lambda: text_graph(t_ids, t_mask)),
                "owl image": (lambda: sessions["detector_image"].run(None, {"views": det_views, "query_embeds": queries}),
                              lambda: image_graph(torch.from_numpy(det_views), torch.from_numpy(queries))),
            }
        else:
            det_graph = GroundingDinoGraph(detector)
            t_det = (torch.from_numpy(det_views), torch.from_numpy(ids), torch.from_numpy(mask))
            detector_stages = {
                "detector": (lambda: sessions["detector"].run(None, {"views": det_views, "input_ids": ids,
                                                                     "attention_mask": mask}),
                             lambda: det_graph(*t_det))}
        stages = {
            **detector_stages,
            "sam2 encoder": (lambda: sessions["sam2_encoder"].run(None, {"views": sam_views}),
                             lambda: enc_graph(torch.from_numpy(sam_views))),
            "sam2 decoder": (lambda: sessions["sam2_decoder"].run(None, dict(zip(("feat_s0", "feat_s1", "embeddings", "boxes"), [*feats, boxes]))),
                             lambda: dec_graph(*t_feats, torch.from_numpy(boxes))),
            "pooling": (lambda: object_features(list(feats[2]), masks, (16, 16)),
                        lambda: object_features(list(feats[2]), masks, (16, 16))),
            "head": (lambda: sessions["head"].run(None, {"current_tokens": tokens, "goal_tokens": tokens,
                                                          "current_box": box, "goal_box": box}),
                     lambda: policy.head(torch.from_numpy(tokens), torch.from_numpy(tokens), torch.from_numpy(box),
                                         torch.from_numpy(box))),
        }
        with torch.no_grad(), exportable_grounding_dino():
            for name, (ort_fn, torch_fn) in stages.items():
                rows[name] = {"onnxruntime": timed(ort_fn, args.runs), "torch": timed(torch_fn, args.runs)}
                o, t = rows[name]["onnxruntime"]["p50"], rows[name]["torch"]["p50"]
                print(f"{name:14s} onnxruntime p50 {o:8.1f} ms   torch eager p50 {t:8.1f} ms   ratio {t / o:5.2f}x", flush=True)
    per_step = {k: r for k, r in rows.items() if k != "owl text/prompt"}  # the prompt is embedded once per episode
    total_o = sum(r["onnxruntime"]["p50"] for r in per_step.values())
    total_t = sum(r["torch"]["p50"] for r in per_step.values())
    print(f"{'step':14s} onnxruntime p50 {total_o:8.1f} ms   torch eager p50 {total_t:8.1f} ms   ratio {total_t / total_o:5.2f}x"
          f"   ({n} view{'s' if n > 1 else ''}, {torch.get_num_threads()} threads)")
    if args.json:
        Path(args.json).write_text(json.dumps({"views": n, "runs": args.runs, "detector": args.detector,
                                               "stages_ms": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
