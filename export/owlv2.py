"""The OWLv2 graphs of a Grounded SAM2 bundle, checked against PyTorch, plus its tokenizer.

``detector_text.onnx``: token ids and attention mask (Q, L) -> ``text_embeds`` (Q, D).
``detector_image.onnx``: uint8 letterboxed views (N, S, S, 3) and ``query_embeds`` (N, Q, D) ->
``logits`` (N, P, Q) and ``boxes`` (N, P, 4, cx cy w h relative to the square). The tokenizer
(``tokenizer.json``, written from the model directory's tokenizer files) is copied next to them
and checked to tokenize like transformers' own tokenizer, so the robot needs neither.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from export.graphs import export_graph
from export.sessions import check_session
from export.parity import check_onnx
from policy.owlv2 import Owlv2ImageGraph, Owlv2TextGraph, owlv2_input_size, owlv2_text_length
from configs.errors import UserError
from runtime.grounded.owlv2 import TOKENIZER_FILE, load_json_tokenizer, tokenize_query

TEXT_FILE, IMAGE_FILE = "detector_text.onnx", "detector_image.onnx"
CHECK_PROMPTS = ("chair", "green chair", "a photo of a blue table")


@dataclass(frozen=True)
class Owlv2Parity:
    """onnxruntime against PyTorch: text embeddings, patch logits and boxes (no top-k: patch for patch)."""

    samples: int
    max_abs_text_diff: float
    max_abs_logit_diff: float
    max_abs_box_diff: float
    tokenizer_agrees: bool
    tolerance: float

    @property
    def passed(self) -> bool:
        return self.tokenizer_agrees and max(self.max_abs_text_diff, self.max_abs_logit_diff,
                                             self.max_abs_box_diff) <= self.tolerance

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def write_tokenizer(model_dir: Path, out_dir: Path, length: int):
    """``tokenizer.json`` of ``model_dir`` into ``out_dir``; the robot's tokenizer read back from it, its pad
    id, and whether it tokenizes like transformers."""
    from transformers import AutoTokenizer

    try:
        reference = AutoTokenizer.from_pretrained(str(model_dir), local_files_only=True)
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot load OWLv2's tokenizer from {model_dir} ({str(exc).splitlines()[0][:120]}): "
                        "the directory needs the tokenizer files saved with the model (vocab.json, merges.txt)") from None
    path = out_dir / TOKENIZER_FILE
    reference.backend_tokenizer.save(str(path))
    pad_id = int(reference.pad_token_id if reference.pad_token_id is not None else 0)
    ours = load_json_tokenizer(path)
    agrees = True
    for prompt in CHECK_PROMPTS:
        expected = reference(prompt, padding="max_length", max_length=length, truncation=True)
        try:
            ids, mask = tokenize_query(ours, prompt, length, pad_id)
        except UserError:
            agrees = False
            continue
        agrees &= ids[0].tolist() == list(expected["input_ids"]) and mask[0].tolist() == list(expected["attention_mask"])
    return ours, pad_id, agrees


def export_owlv2(model: nn.Module, model_dir: Path, out_dir: Path, opset: int,
                 tolerance: float = 5e-3) -> tuple[dict[str, Path], int, Owlv2Parity]:
    """Write both towers and the tokenizer into ``out_dir``; return the graphs, the pad id and the parity."""
    length, side = owlv2_text_length(model), owlv2_input_size(model)
    tokenizer, pad_id, tokenizer_agrees = write_tokenizer(Path(model_dir), out_dir, length)
    ids, mask = (np.concatenate(a) for a in zip(*(tokenize_query(tokenizer, p, length, pad_id) for p in CHECK_PROMPTS[:2])))
    text, image = Owlv2TextGraph(model).eval(), Owlv2ImageGraph(model).eval()
    text_example = (torch.from_numpy(ids), torch.from_numpy(mask))
    paths = {"detector_text": export_graph(text, text_example, ("input_ids", "attention_mask"), "text_embeds",
                                           out_dir / TEXT_FILE, opset)}
    with torch.no_grad():
        torch_text = text(*text_example).numpy()
    views = np.random.default_rng(0).integers(0, 256, size=(2, side, side, 3), dtype=np.uint8)
    query = np.repeat(torch_text[:1][None], 2, 0)
    image_example = (torch.from_numpy(views), torch.from_numpy(query))
    paths["detector_image"] = export_graph(image, image_example, ("views", "query_embeds"), ("logits", "boxes"),
                                           out_dir / IMAGE_FILE, opset)
    with torch.no_grad():
        torch_logits, torch_boxes = (t.numpy() for t in image(*image_example))
    for path in paths.values():
        check_onnx(path)
    ort_text = check_session(paths["detector_text"]).run(["text_embeds"], {"input_ids": ids, "attention_mask": mask})[0]
    ort_logits, ort_boxes = check_session(paths["detector_image"]).run(["logits", "boxes"],
                                                                     {"views": views, "query_embeds": query})
    parity = Owlv2Parity(
        samples=len(views), max_abs_text_diff=float(np.abs(ort_text - torch_text).max()),
        max_abs_logit_diff=float(np.abs(ort_logits - torch_logits).max()),
        max_abs_box_diff=float(np.abs(ort_boxes - torch_boxes).max()), tokenizer_agrees=tokenizer_agrees,
        tolerance=tolerance)
    if not parity.passed:
        raise UserError(f"the OWLv2 graphs disagree with PyTorch: tokenizer {'agrees' if tokenizer_agrees else 'differs'}, "
                        f"max |text diff| {parity.max_abs_text_diff:.2e}, |logit diff| {parity.max_abs_logit_diff:.2e}, "
                        f"|box diff| {parity.max_abs_box_diff:.2e} (allowed {tolerance:.0e}): try another --opset")
    return paths, pad_id, parity
