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
from export.parity import check_onnx, cpu_session
from policy.grounding_dino import GroundingDinoGraph, exportable_grounding_dino
from runtime.detector import VOCAB_FILE, load_tokenizer, tokenize_prompt
from runtime.errors import UserError

DETECTOR_FILE = "detector.onnx"
INPUTS = ("views", "input_ids", "attention_mask")
OUTPUTS = ("logits", "boxes")


@dataclass(frozen=True)
class DetectorParity:
    samples: int
    max_abs_box_diff: float
    max_abs_logit_diff: float
    masked_positions_agree: bool
    tolerance: float

    @property
    def passed(self) -> bool:
        return self.masked_positions_agree and max(self.max_abs_box_diff, self.max_abs_logit_diff) <= self.tolerance

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def export_grounding_dino(model: nn.Module, vocab: Path, out_dir: Path, image_size: tuple[int, int], text_length: int,
                          opset: int, prompt: str = "chair", tolerance: float = 1e-3) -> tuple[Path, DetectorParity]:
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
    session = cpu_session(path)
    ort_logits, ort_boxes = session.run(list(OUTPUTS), dict(zip(INPUTS, [views, batch_ids, batch_mask])))
    finite = np.isfinite(torch_logits)
    parity = DetectorParity(
        samples=2,
        max_abs_box_diff=float(np.abs(ort_boxes - torch_boxes).max()),
        max_abs_logit_diff=float(np.abs(ort_logits[finite] - torch_logits[finite]).max()) if finite.any() else 0.0,
        masked_positions_agree=bool(np.array_equal(np.isfinite(ort_logits), finite)),
        tolerance=tolerance,
    )
    if not parity.passed:
        raise UserError(f"detector.onnx disagrees with PyTorch: max |box diff| {parity.max_abs_box_diff:.2e}, "
                        f"max |logit diff| {parity.max_abs_logit_diff:.2e} (allowed {tolerance:.0e}), masked positions "
                        f"{'agree' if parity.masked_positions_agree else 'differ'}: try another --opset")
    return path, parity
