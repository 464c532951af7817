"""Checks a bundle must pass before it is written: ONNX validity and onnxruntime == PyTorch."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch

from export.graphs import BOX_INPUTS, ENCODER_INPUT, HEAD_INPUTS
from export.sessions import check_session
from export.settings import ParityConfig
from policy.model import NavigationPolicy
from configs.errors import UserError


def check_onnx(path: Path) -> None:
    """``onnx.checker`` with full shape inference; raises ``UserError`` on an invalid graph."""
    try:
        onnx.checker.check_model(str(path), full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as exc:
        raise UserError(f"{path.name} fails onnx.checker: {str(exc).splitlines()[0]}") from None


@dataclass(frozen=True)
class ParityReport:
    """How far onnxruntime's outputs are from PyTorch's on random inputs."""

    samples: int
    max_abs_logit_diff: float
    tolerance: float
    argmax_agreement: float
    max_abs_token_diff: float | None
    batch_checked: int

    @property
    def passed(self) -> bool:
        return self.max_abs_logit_diff <= self.tolerance and self.argmax_agreement == 1.0

    def to_dict(self) -> dict:
        return {
            "samples": self.samples,
            "max_abs_logit_diff": self.max_abs_logit_diff,
            "tolerance": self.tolerance,
            "argmax_agreement": self.argmax_agreement,
            "max_abs_token_diff": self.max_abs_token_diff,
            "batch_checked": self.batch_checked,
        }

    def failure(self) -> str:
        problems = []
        if self.max_abs_logit_diff > self.tolerance:
            problems.append(
                f"max |logit difference| {self.max_abs_logit_diff:.3g} exceeds {self.tolerance:.3g} "
                f"by {self.max_abs_logit_diff - self.tolerance:.3g}"
            )
        if self.argmax_agreement < 1.0:
            problems.append(f"argmax actions agree on only {self.argmax_agreement:.1%} of samples")
        return "; ".join(problems)


def _random_views(rng: np.random.Generator, policy: NavigationPolicy) -> np.ndarray:
    height, width = policy.config.image_size
    return rng.integers(0, 256, size=(len(policy.config.views), height, width, 3), dtype=np.uint8)


def _random_features(rng: np.random.Generator, policy: NavigationPolicy) -> np.ndarray:
    """Masked SAM2 features: drawn with the head's own token statistics where the mask is, zero elsewhere.

    Statistics measured by lm-train make standardised inputs look like the training data; plain
    N(0, 1) features, divided by a trained head's small stds, would drive it far outside anything
    it sees and magnify rounding differences that real inputs never show.
    """
    shape = policy.config.token_shape
    mean = policy.token_mean.detach().numpy().reshape(1, -1, 1, 1)
    std = policy.token_std.detach().numpy().reshape(1, -1, 1, 1)
    values = (mean + std * rng.standard_normal(shape)).astype(np.float32)
    mask = rng.random(shape[-2:]) < 0.5
    return values * mask


def _torch_views(views: np.ndarray) -> torch.Tensor:
    """(V, H, W, 3) uint8 -> (1, V, 3, H, W) float in [0, 1], the policy's forward() input."""
    return torch.from_numpy(views).permute(0, 3, 1, 2).float().div(255.0).unsqueeze(0)


def check_parity(
    policy: NavigationPolicy,
    encoder_path: Path | None,
    head_path: Path,
    settings: ParityConfig,
) -> ParityReport:
    """Run PyTorch and onnxruntime on the same random inputs and compare logits and actions.

    The whole chain is compared: ``policy(current, goal)`` against encoder.onnx on both view sets
    followed by head.onnx, so a mistake in the split between the two graphs shows up too.
    """
    policy.eval()
    rng = np.random.default_rng(settings.seed)
    head = check_session(head_path, settings.threads)
    encoder = check_session(encoder_path, settings.threads) if encoder_path is not None else None
    token_shape = policy.config.token_shape

    def ort_tokens(views: np.ndarray) -> np.ndarray:
        if encoder is None:
            return views[None]
        tokens = encoder.run(None, {ENCODER_INPUT: views})[0]
        return tokens.reshape(-1, *token_shape)

    box_inputs = policy.config.box_inputs

    def random_boxes(batch: int) -> tuple[np.ndarray, ...]:
        # gsam2 heads: (x0, y0, x1, y1, found) per side
        return tuple(rng.random((batch, 5)).astype(np.float32) for _ in BOX_INPUTS) if box_inputs else ()

    def run_head(current: np.ndarray, goal: np.ndarray, boxes: tuple[np.ndarray, ...]) -> np.ndarray:
        return head.run(None, dict(zip(HEAD_INPUTS + BOX_INPUTS, (current, goal, *boxes))))[0]

    def torch_policy(current: torch.Tensor, goal: torch.Tensor, boxes: tuple[np.ndarray, ...]) -> np.ndarray:
        with torch.no_grad():
            return policy(current, goal, *(torch.from_numpy(b) for b in boxes)).numpy()

    worst_logit, worst_token, agree = 0.0, None, 0
    currents, goals, all_boxes = [], [], []
    for _ in range(settings.samples):
        if encoder is None:
            current, goal = _random_features(rng, policy), _random_features(rng, policy)
            torch_current, torch_goal = torch.from_numpy(current)[None], torch.from_numpy(goal)[None]
        else:
            current, goal = _random_views(rng, policy), _random_views(rng, policy)
            torch_current, torch_goal = _torch_views(current), _torch_views(goal)
        boxes = random_boxes(1)
        currents.append(current)
        goals.append(goal)
        all_boxes.append(boxes)
        expected = torch_policy(torch_current, torch_goal, boxes)
        with torch.no_grad():
            expected_tokens = policy.encode(torch_current).numpy() if encoder is not None else None
        current_tokens = ort_tokens(current)
        logits = run_head(current_tokens, ort_tokens(goal), boxes)
        if expected_tokens is not None:
            diff = float(np.max(np.abs(current_tokens - expected_tokens)))
            worst_token = diff if worst_token is None else max(worst_token, diff)
        worst_logit = max(worst_logit, float(np.max(np.abs(logits - expected))))
        agree += int(np.array_equal(logits.argmax(-1), expected.argmax(-1)))

    # The batch dimension is dynamic: run two samples as one batch and expect the same logits.
    batch = min(2, settings.samples)
    if encoder is None:
        batch_current = np.stack(currents[:batch])
        batch_goal = np.stack(goals[:batch])
    else:
        batch_current = ort_tokens(np.concatenate(currents[:batch]))
        batch_goal = ort_tokens(np.concatenate(goals[:batch]))
    batch_boxes = tuple(np.concatenate(side) for side in zip(*all_boxes[:batch]))
    batched = run_head(batch_current, batch_goal, batch_boxes)
    if encoder is None:
        expected = torch_policy(torch.from_numpy(batch_current), torch.from_numpy(batch_goal), batch_boxes)
    else:
        expected = torch_policy(torch.cat([_torch_views(v) for v in currents[:batch]]),
                                torch.cat([_torch_views(v) for v in goals[:batch]]), batch_boxes)
    worst_logit = max(worst_logit, float(np.max(np.abs(batched - expected))))

    return ParityReport(
        samples=settings.samples,
        max_abs_logit_diff=worst_logit,
        tolerance=settings.max_abs_logit_diff,
        argmax_agreement=agree / settings.samples,
        max_abs_token_diff=worst_token,
        batch_checked=batch,
    )
