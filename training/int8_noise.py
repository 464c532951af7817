"""The static-int8 encoder's own token errors, as training noise for a head that must keep its decisions under it.

A head trained on a frozen encoder decides near-ties on small differences of its tokens, and the
static-int8 encoder that lm-export ships moves every token a little (about 0.1 token standard
deviations, rms, at 224x224). Gaussian noise on the tokens hardly prepares the head for that
error: per-view pooling averages independent noise over a view's tokens (49 at 224x224), while
the int8 error is correlated across positions and channels. So ``lm-train --int8-noise K``
quantizes its frozen encoder as lm-export would (static QDQ, per-channel weights, the export
config's calibration), records the int8-minus-fp32 tokens of training frames, and adds K times
one of them, chosen at random, to each training view's tokens. The bank is centred (its mean over
all frames removed), so the head learns to ignore the error's shape without learning its offset.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import torch

from export.calibration import Frames
from export.graphs import ENCODER_INPUT, export_encoder
from export.quantize import quantize_static_encoder
from export.sessions import check_session
from export.settings import STATIC_ENCODERS, QuantizationConfig
from policy.model import NavigationPolicy
from policy.token_errors import ErrorBank
from configs.errors import UserError


def _spread(indices: np.ndarray, count: int, offset: float) -> np.ndarray:
    """``count`` of ``indices`` spread over all of them (so over all episodes), starting ``offset`` of a gap in."""
    count = min(count, len(indices))
    picks = ((np.arange(count) + offset) * len(indices) / count).astype(int)
    return indices[np.unique(np.clip(picks, 0, len(indices) - 1))]


def int8_error_bank(model: NavigationPolicy, views: np.ndarray, goals: np.ndarray, goal_index: np.ndarray,
                    train_index: np.ndarray,
                    settings: QuantizationConfig, calibrate: int = 40, samples: int = 300,
                    opset: int = 18) -> ErrorBank:
    """Quantize ``model``'s encoder on ``calibrate`` training samples and record its errors on ``samples`` others.

    ``views``: every sample's uint8 views (N, V, H, W, 3); ``goals``: the goal views (G, V, H, W, 3)
    and ``goal_index`` each sample's row of them; ``train_index``: the samples it may use (never the
    held-out ones).
    """
    if model.config.encoder not in STATIC_ENCODERS:
        raise UserError(f"--int8-noise models lm-export's static int8 encoder (ResNet18); a {model.config.encoder} "
                        "head is quantized otherwise: drop --int8-noise (or use --token-noise)")
    if calibrate < 1 or samples < 1 or len(train_index) < 2:
        raise UserError("--int8-noise needs at least one calibration and one error sample: record more episodes")
    calibration = _spread(train_index, calibrate, 0.0)
    measured = _spread(np.setdiff1d(train_index, calibration), samples, 0.5)
    if len(measured) == 0:
        measured = calibration
    with tempfile.TemporaryDirectory(prefix="lm-int8-noise-") as tmp:
        fp32 = export_encoder(model, Path(tmp) / "encoder.onnx", opset)
        int8 = Path(tmp) / "encoder.int8.onnx"
        quantize_static_encoder(fp32, int8, Frames(views[calibration], goals[goal_index[calibration]], "training samples"),
                                settings.method, settings.batch, settings.percentile, settings.chunk_images)
        reference, quantized = check_session(fp32, 0), check_session(int8, 0, int8=True)
        errors = np.concatenate([quantized.run(None, {ENCODER_INPUT: views[i]})[0]
                                 - reference.run(None, {ENCODER_INPUT: views[i]})[0] for i in measured])
    errors -= errors.mean(axis=0, keepdims=True)
    return ErrorBank(torch.from_numpy(errors.astype(np.float32)), len(calibration), len(measured), settings.method)
