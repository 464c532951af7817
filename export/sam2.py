"""SAM2's two graphs for a Grounded SAM2 bundle, checked against PyTorch before they are kept.

``sam2_encoder.onnx``: uint8 RGB views (N, S, S, 3) -> ``feat_s0``, ``feat_s1`` (the high-res
features the mask decoder uses) and ``embeddings`` (N, 256, S/16, S/16), the features the
policy's head sees through the mask. ``sam2_decoder.onnx``: those three and one box per view
(N, 1, 4, input pixels) -> ``mask_logits`` (N, S/4, S/4) and ``iou`` (N,). Parity: the largest
difference of every encoder output, and masks compared by IoU of ``logits > 0``.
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
from policy.sam2 import Sam2DecoderGraph, Sam2EncoderGraph, sam2_input_size
from configs.errors import UserError
from runtime.grounded.features import mask_iou

ENCODER_FILE = "sam2_encoder.onnx"
DECODER_FILE = "sam2_decoder.onnx"
ENCODER_INPUTS = ("views",)
ENCODER_OUTPUTS = ("feat_s0", "feat_s1", "embeddings")
DECODER_INPUTS = (*ENCODER_OUTPUTS, "boxes")
DECODER_OUTPUTS = ("mask_logits", "iou")


@dataclass(frozen=True)
class Sam2Parity:
    samples: int
    max_abs_embedding_diff: float
    max_abs_mask_logit_diff: float
    min_mask_iou: float
    embedding_tolerance: float
    min_mask_iou_required: float

    @property
    def passed(self) -> bool:
        return self.max_abs_embedding_diff <= self.embedding_tolerance and self.min_mask_iou >= self.min_mask_iou_required

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def random_boxes(rng: np.random.Generator, count: int, side: int) -> np.ndarray:
    """``count`` boxes (count, 1, 4) at least a quarter of the image wide and high."""
    corner = rng.uniform(0, 0.5 * side, size=(count, 2))
    size = rng.uniform(0.25 * side, 0.5 * side, size=(count, 2))
    return np.concatenate([corner, corner + size], axis=1).reshape(count, 1, 4).astype(np.float32)


def export_sam2(model: nn.Module, out_dir: Path, opset: int, samples: int = 2, seed: int = 0,
                embedding_tolerance: float = 1e-3, min_mask_iou: float = 0.99) -> tuple[dict[str, Path], Sam2Parity]:
    """Write both graphs into ``out_dir``, check them, and refuse (``UserError``) if they disagree."""
    side = sam2_input_size(model)
    encoder, decoder = Sam2EncoderGraph(model).eval(), Sam2DecoderGraph(model).eval()
    rng = np.random.default_rng(seed)
    example_views = torch.zeros(2, side, side, 3, dtype=torch.uint8)
    with torch.no_grad():
        example_features = encoder(example_views)
    example_boxes = torch.from_numpy(random_boxes(rng, 2, side))
    paths = {
        "sam2_encoder": export_graph(encoder, (example_views,), ENCODER_INPUTS, ENCODER_OUTPUTS,
                                     out_dir / ENCODER_FILE, opset),
        "sam2_decoder": export_graph(decoder, (*example_features, example_boxes), DECODER_INPUTS, DECODER_OUTPUTS,
                                     out_dir / DECODER_FILE, opset),
    }
    for path in paths.values():
        check_onnx(path)
    parity = check_sam2_parity(encoder, decoder, paths, rng, samples, embedding_tolerance, min_mask_iou)
    if not parity.passed:
        raise UserError(
            f"SAM2 graphs disagree with PyTorch: max |embedding diff| {parity.max_abs_embedding_diff:.2e} "
            f"(allowed {embedding_tolerance:.0e}), min mask IoU {parity.min_mask_iou:.3f} (needed {min_mask_iou}): "
            "try another --opset, or report the model"
        )
    return paths, parity


def check_sam2_parity(encoder: nn.Module, decoder: nn.Module, paths: dict[str, Path], rng: np.random.Generator,
                      samples: int, embedding_tolerance: float, min_mask_iou: float) -> Sam2Parity:
    side = sam2_input_size(encoder.model)
    enc_session, dec_session = check_session(paths["sam2_encoder"]), check_session(paths["sam2_decoder"])
    views = rng.integers(0, 256, size=(samples, side, side, 3), dtype=np.uint8)
    boxes = random_boxes(rng, samples, side)
    with torch.no_grad():
        torch_features = encoder(torch.from_numpy(views))
        torch_logits, _ = decoder(*torch_features, torch.from_numpy(boxes))
    ort_features = enc_session.run(list(ENCODER_OUTPUTS), {"views": views})
    ort_logits, _ = dec_session.run(list(DECODER_OUTPUTS), dict(zip(DECODER_INPUTS, [*ort_features, boxes])))
    embedding_diff = max(float(np.abs(o - t.numpy()).max()) for o, t in zip(ort_features, torch_features))
    ious = [mask_iou(o > 0, t > 0) for o, t in zip(ort_logits, torch_logits.numpy())]
    return Sam2Parity(samples, embedding_diff, float(np.abs(ort_logits - torch_logits.numpy()).max()),
                      float(min(ious)), embedding_tolerance, min_mask_iou)
