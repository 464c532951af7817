"""The Grounding DINO graph of a Grounded SAM2 bundle, checked against PyTorch, plus its tokenizer.

``detector.onnx``: uint8 RGB views (N, H, W, 3) at the bundle's detector size and the prompt's
token ids and attention mask (N, L) -> ``logits`` (N, Q, max_text_len) and ``boxes`` (N, Q, 4,
cx cy w h relative). The prompt is tokenized on the robot with the ``tokenizers`` package from
the vocabulary copied into the bundle, so neither torch nor transformers is needed there.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from export.graphs import export_graph
from export.sessions import check_session
from export.parity import check_onnx
from policy.grounding_dino import GroundingDinoGraph, exportable_grounding_dino
from runtime.grounded.detector import VOCAB_FILE, load_tokenizer, tokenize_prompt
from configs.errors import UserError

DETECTOR_FILE = "detector.onnx"
INPUTS = ("views", "input_ids", "attention_mask")
OUTPUTS = ("logits", "boxes")


@dataclass(frozen=True)
class DetectorParity:
    """onnxruntime against PyTorch, query by query and as a set of boxes.

    Grounding DINO picks its queries with a top-k over encoder proposals; two proposals whose
    scores tie to float precision may swap places, which changes those two queries (their
    content embeddings follow the slot) but not the set of boxes. So: the fraction of queries
    that agree exactly must be >= ``min_query_agreement``, every ONNX box must have a PyTorch
    box within ``tolerance``, and the -inf (masked text) positions must be the same.
    """

    samples: int
    query_agreement: float
    max_abs_box_diff: float
    max_abs_logit_diff: float
    masked_positions_agree: bool
    tolerance: float
    min_query_agreement: float

    @property
    def passed(self) -> bool:
        return (self.masked_positions_agree and self.query_agreement >= self.min_query_agreement
                and max(self.max_abs_box_diff, self.max_abs_logit_diff) <= self.tolerance)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def compare_detections(ort_logits: np.ndarray, ort_boxes: np.ndarray, torch_logits: np.ndarray, torch_boxes: np.ndarray,
                       tolerance: float, min_query_agreement: float) -> DetectorParity:
    """Parity of (N, Q, T) logits and (N, Q, 4) boxes; see ``DetectorParity``."""
    finite = np.isfinite(torch_logits)
    masked_agree = bool(np.array_equal(np.isfinite(ort_logits), finite))
    with np.errstate(invalid="ignore"):  # -inf - -inf at masked positions, replaced by 0 below
        logit_diff = np.where(finite & np.isfinite(ort_logits), np.abs(ort_logits - torch_logits), 0.0).max(-1)
    box_diff = np.abs(ort_boxes - torch_boxes).max(-1)
    agree = (box_diff <= tolerance) & (logit_diff <= tolerance)
    nearest = np.abs(ort_boxes[:, :, None, :] - torch_boxes[:, None, :, :]).max(-1).min(-1)
    return DetectorParity(
        samples=int(ort_boxes.shape[0]), query_agreement=float(agree.mean()), max_abs_box_diff=float(nearest.max()),
        max_abs_logit_diff=float(logit_diff[agree].max()) if agree.any() else float("inf"),
        masked_positions_agree=masked_agree, tolerance=tolerance, min_query_agreement=min_query_agreement)


def export_grounding_dino(model: nn.Module, vocab: Path, out_dir: Path, image_size: tuple[int, int], text_length: int,
                          opset: int, prompt: str = "chair", tolerance: float = 5e-3,
                          min_query_agreement: float = 0.95) -> tuple[Path, DetectorParity]:
    """Write ``detector.onnx`` and the tokenizer vocabulary into ``out_dir``; refuse graphs that disagree."""
    if not Path(vocab).is_file():
        raise UserError(f"tokenizer vocabulary {vocab} does not exist: pass the vocab.txt of the detector's text model")
    if text_length > model.config.max_text_len:
        raise UserError(f"text length {text_length} exceeds the detector's max_text_len {model.config.max_text_len}")
    shutil.copyfile(vocab, out_dir / VOCAB_FILE)
    tokenizer = load_tokenizer(out_dir / VOCAB_FILE)
    ids, mask = tokenize_prompt(tokenizer, prompt, text_length)
    graph = GroundingDinoGraph(model).eval()
    height, width = image_size
    rng = np.random.default_rng(0)
    views = rng.integers(0, 256, size=(2, height, width, 3), dtype=np.uint8)
    batch_ids, batch_mask = np.repeat(ids[None], 2, 0), np.repeat(mask[None], 2, 0)
    example = (torch.from_numpy(views), torch.from_numpy(batch_ids), torch.from_numpy(batch_mask))
    with exportable_grounding_dino():
        path = export_graph(graph, example, INPUTS, OUTPUTS, out_dir / DETECTOR_FILE, opset)
        check_onnx(path)
        with torch.no_grad():
            torch_logits, torch_boxes = (t.numpy() for t in graph(*example))
    session = check_session(path)
    ort_logits, ort_boxes = session.run(list(OUTPUTS), dict(zip(INPUTS, [views, batch_ids, batch_mask])))
    parity = compare_detections(ort_logits, ort_boxes, torch_logits, torch_boxes, tolerance, min_query_agreement)
    if not parity.passed:
        raise UserError(f"detector.onnx disagrees with PyTorch: {parity.query_agreement:.1%} of queries agree "
                        f"(needed {min_query_agreement:.0%}), max |box diff| {parity.max_abs_box_diff:.2e}, max |logit diff| "
                        f"{parity.max_abs_logit_diff:.2e} (allowed {tolerance:.0e}), masked positions "
                        f"{'agree' if parity.masked_positions_agree else 'differ'}: try another --opset")
    return path, parity
