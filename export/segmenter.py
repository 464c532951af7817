"""The category segmenter's stage of a geometry bundle: ``segmenter.onnx``, checked against PyTorch.

``lm-export GEOMETRY.pt --segmenter SEG.pt`` exports the segmenter beside the geometry head: the
graph takes uint8 views (B, H, W, 3) and gives one logit per category and pixel (B, C, H, W). The
parity check runs both on rendered-looking inputs (smooth random colour fields with hard-edged
blobs, where a mask's edge falls between pixels the way it does on a camera frame) and requires
the logits to agree within ``segmenter.max_abs_logit_diff`` and the masks (logit > 0) on all but
``segmenter.max_pixel_disagreement`` of the pixels. The manifest's ``segmenter`` entry holds the
categories, the prompt vocabulary and the training figures the checkpoint carries.

With ``segmenter.try_int8`` a static-int8 copy (QDQ, per-channel weights, activation ranges from
such views) is made and kept only where it passes both gates: its masks' IoU with the fp32
graph's at least ``segmenter.min_int8_iou`` on other views, and its median four-view run faster
than the fp32 graph's on this machine. The manifest records the figures and the decision either way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from export.graphs import export_graph
from export.parity import check_onnx
from export.sessions import check_session

SEGMENTER_FILE = "segmenter.onnx"
SEGMENTER_INPUT = "views"
SEGMENTER_OUTPUT = "logits"


@dataclass(frozen=True)
class SegmenterParity:
    samples: int
    max_abs_logit_diff: float
    pixel_disagreement: float
    tolerance: float
    max_disagreement: float

    @property
    def passed(self) -> bool:
        return self.max_abs_logit_diff <= self.tolerance and self.pixel_disagreement <= self.max_disagreement

    def failure(self) -> str:
        return (f"segmenter max |logit diff| {self.max_abs_logit_diff:.3g} (limit {self.tolerance:.3g}), masks differ on "
                f"{self.pixel_disagreement:.3%} of pixels (limit {self.max_disagreement:.3%})")

    def to_dict(self) -> dict:
        return {"samples": self.samples, "max_abs_logit_diff": self.max_abs_logit_diff,
                "pixel_disagreement": self.pixel_disagreement, "tolerance": self.tolerance,
                "max_disagreement": self.max_disagreement}


def parity_views(count: int, size: tuple[int, int], seed: int) -> np.ndarray:
    """Smooth colour fields with a few hard-edged blobs, uint8 (count, H, W, 3)."""
    rng = np.random.default_rng(seed)
    height, width = size
    views = np.empty((count, height, width, 3), np.uint8)
    for i in range(count):
        coarse = rng.uniform(0, 255, (max(2, height // 16), max(2, width // 16), 3)).astype(np.float32)
        image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
        for _ in range(int(rng.integers(1, 4))):
            centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
            axes = (int(rng.integers(4, width // 3)), int(rng.integers(4, height // 3)))
            cv2.ellipse(image, centre, axes, float(rng.uniform(0, 180)), 0, 360, rng.uniform(0, 255, 3).tolist(), -1)
        views[i] = np.clip(image, 0, 255).astype(np.uint8)
    return views


def check_segmenter_parity(model, path: Path, settings) -> SegmenterParity:
    config = settings.segmenter
    views = parity_views(config.samples, tuple(model.config.input_size), settings.parity.seed)
    session = check_session(path, settings.parity.threads)
    ours = np.concatenate([session.run(None, {SEGMENTER_INPUT: views[i:i + 4]})[0] for i in range(0, len(views), 4)])
    with torch.no_grad():
        reference = model(torch.from_numpy(views)).numpy()
    diff = float(np.abs(ours - reference).max())
    disagreement = float(((ours > 0) != (reference > 0)).mean())
    return SegmenterParity(len(views), diff, disagreement, config.max_abs_logit_diff, config.max_pixel_disagreement)


class _Views:
    """What ``export.quantize.quantize_static_encoder`` reads its calibration images from."""

    def __init__(self, images: np.ndarray) -> None:
        self._images = images

    def images(self) -> np.ndarray:
        return self._images


def median_ms(session, views: np.ndarray, runs: int = 30) -> float:
    feed = {SEGMENTER_INPUT: views}
    for _ in range(3):
        session.run(None, feed)
    samples = []
    for _ in range(runs):
        began = time.perf_counter()
        session.run(None, feed)
        samples.append((time.perf_counter() - began) * 1e3)
    return float(np.median(samples))


def try_int8(fp32: Path, staging: Path, size: tuple[int, int], settings, progress) -> tuple[Path | None, dict[str, Any]]:
    """A static-int8 segmenter in ``staging`` where it passes the gates (else removed); returns (path or None, report)."""
    from export.quantize import quantize_static_encoder

    config = settings.segmenter
    out = staging / "segmenter.int8.onnx"
    calibration = parity_views(config.int8_calibration_views, size, settings.parity.seed + 1)
    quantize_static_encoder(fp32, out, _Views(calibration), "minmax", 4)
    views = parity_views(16, size, settings.parity.seed + 2)
    reference, low = check_session(fp32, settings.parity.threads), check_session(out, settings.parity.threads)
    masks32 = np.concatenate([reference.run(None, {SEGMENTER_INPUT: views[i:i + 4]})[0] > 0 for i in range(0, 16, 4)])
    masks8 = np.concatenate([low.run(None, {SEGMENTER_INPUT: views[i:i + 4]})[0] > 0 for i in range(0, 16, 4)])
    iou = float((masks32 & masks8).sum() / max(1, (masks32 | masks8).sum()))
    latency = {"fp32": median_ms(reference, views[:4]), "int8": median_ms(low, views[:4])}
    problems = []
    if iou < config.min_int8_iou:
        problems.append(f"mask IoU with fp32 {iou:.3f} < {config.min_int8_iou}")
    if latency["int8"] >= latency["fp32"]:
        problems.append(f"not faster here ({latency['int8']:.1f} ms against fp32 {latency['fp32']:.1f} ms for four views)")
    report = {"kept": not problems, "iou_with_fp32": iou, "latency_ms": latency, "refused_because": "; ".join(problems)}
    progress.note(f"segmenter int8: {'kept' if not problems else 'refused: ' + report['refused_because']}")
    if problems:
        out.unlink()
        return None, report
    return out, report


def export_segmenter(model, staging: Path, settings, source: dict[str, Any], progress) -> tuple[Path, dict[str, Any]]:
    """Write ``segmenter.onnx`` into ``staging`` and check it; returns (path, the manifest's entry)."""
    from configs.errors import UserError

    model.eval()
    height, width = model.config.input_size
    path = staging / SEGMENTER_FILE
    with progress.step(f"exporting {SEGMENTER_FILE} (category segmenter at {height}x{width}, "
                       f"categories {', '.join(model.config.categories)})"):
        example = (torch.zeros(2, height, width, 3, dtype=torch.uint8),)
        export_graph(model, example, (SEGMENTER_INPUT,), SEGMENTER_OUTPUT, path, settings.opset)
        check_onnx(path)
    with progress.step(f"comparing the segmenter in onnxruntime with PyTorch on {settings.segmenter.samples} views"):
        parity = check_segmenter_parity(model, path, settings)
    progress.note(f"segmenter max |logit diff| {parity.max_abs_logit_diff:.2e}, masks differ on "
                  f"{parity.pixel_disagreement:.4%} of pixels")
    if not parity.passed:
        raise UserError(f"onnxruntime disagrees with PyTorch on the segmenter, bundle not written: {parity.failure()}")
    precision, int8 = "fp32", None
    if settings.segmenter.try_int8:
        with progress.step("trying a static-int8 segmenter against its gates"):
            low, int8 = try_int8(path, staging, (height, width), settings, progress)
        if low is not None:
            path.unlink()
            path = low.rename(path)
            precision = "int8"
    entry = {"categories": list(model.config.categories), "vocabulary": dict(model.config.vocabulary),
             "input": {"height": height, "width": width, "channels": 3, "dtype": "uint8", "layout": "NHWC",
                       "color": "RGB"},
             "output": SEGMENTER_OUTPUT, "precision": precision, "int8": int8, "parity": parity.to_dict(), "source": source,
             "training": dict(getattr(model, "training_info", {}) or {})}
    return path, entry
