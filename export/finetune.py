"""Quantization-aware fine-tuning of a static-int8 encoder's weights, with its calibrated ranges kept.

onnxruntime's static QDQ rounds every convolution weight to the nearest step of its channel's
int8 grid. Which way a weight near a rounding boundary goes costs nothing in size or speed, but
decides how far the int8 tokens drift from the fp32 ones, and a policy head flips its near-tie
decisions on that drift (measured on a ResNet18-uni head at 224x224: weights rounded alone cost
2.5 points of all-three agreement). Here the QDQ graph itself runs in torch: activations
fake-quantized with the scales and zero points it was calibrated with, weights with their
per-channel int8 grid (absmax / 127, as onnxruntime computes it), gradients passed straight
through the rounding (the mirror: ``export.qdq_mirror``). Its convolution weights and biases are
nudged, on the calibration frames only, so that the head's logits on the int8 tokens follow those
on the fp32 tokens, and the graph is written back with the new int8 weights (with
``quantization.weight_rounding=learned``, rounded as ``export.rounding`` learns). Its activation
ranges, and so its kernels and speed, stay those calibrated; the exporter's checks then judge it
on the held-out frames as before.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from export.calibration import Frames
from export.graphs import ENCODER_INPUT
from export.qdq_mirror import mirror_of
from export.rounding import learn_rounding
from export.sessions import check_session
from policy.model import NavigationPolicy

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class FinetuneResult:
    """What the fine-tuning did, for the export's report."""

    epochs: int
    samples: int
    steps: int
    logit_mse_before: float
    logit_mse_after: float
    token_error_before: float
    token_error_after: float
    seconds: float
    rounding: str = ""  # quantization.weight_rounding=learned: what the learned rounding did after

    def summary(self) -> str:
        return (f"int8 weights fine-tuned on {self.samples} calibration samples ({self.epochs} epochs, {self.steps} steps, "
                f"{self.seconds:.0f} s): against fp32, head logit MSE {self.logit_mse_before:.4f} -> "
                f"{self.logit_mse_after:.4f}, token MSE (in token stds) {self.token_error_before:.4f} -> "
                f"{self.token_error_after:.4f}" + (f"; {self.rounding}" if self.rounding else ""))


def _fp32_tokens(fp32_encoder: Path, frames: Frames) -> tuple[torch.Tensor, torch.Tensor]:
    session = check_session(fp32_encoder, threads=0)
    encode = lambda views: session.run(None, {ENCODER_INPUT: views})[0]  # noqa: E731
    return (torch.from_numpy(np.stack([encode(v) for v in frames.views])),
            torch.from_numpy(np.stack([encode(g) for g in frames.goals])))


@contextmanager
def _frozen(module: nn.Module) -> Iterator[None]:
    """The policy's own weights take no gradients while the encoder's int8 copy is trained through it."""
    flags = [(p, p.requires_grad) for p in module.parameters()]
    try:
        for parameter, _ in flags:
            parameter.requires_grad_(False)
        yield
    finally:
        for parameter, flag in flags:
            parameter.requires_grad_(flag)


def finetune_int8_encoder(qdq: Path, fp32_encoder: Path, policy: NavigationPolicy, frames: Frames, settings,
                          log_line: Callable[[str], None] | None = None) -> FinetuneResult:
    """Rewrite ``qdq``'s int8 weights so that ``policy``'s head decides on its tokens as on ``fp32_encoder``'s.

    ``frames``: the calibration samples (never the hold-out the checks use). ``settings``: the
    export config's ``quantization`` section (finetune_epochs, finetune_lr, finetune_batch,
    finetune_token_weight, finetune_seed). The token term is weighed by the head's own per-channel
    token scale, as the head weighs its inputs.
    """
    with _frozen(policy):
        return _finetune(qdq, fp32_encoder, policy.eval(), frames, settings, log_line or log.info)


def _finetune(qdq: Path, fp32_encoder: Path, policy: NavigationPolicy, frames: Frames, settings,
              say: Callable[[str], None]) -> FinetuneResult:
    began = time.monotonic()
    head = policy.head
    mirror = mirror_of(qdq, fp32_encoder)
    current32, goal32 = _fp32_tokens(fp32_encoder, frames)
    scale = policy.token_std.reshape(1, 1, -1, 1, 1)
    count, batch = len(frames), min(settings.finetune_batch, len(frames))
    with torch.no_grad():
        target = torch.cat([head(current32[i:i + 16], goal32[i:i + 16]) for i in range(0, count, 16)])

    def logits_of(index: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        images = np.concatenate([frames.views[index], frames.goals[index]])
        tokens = mirror(torch.from_numpy(images.reshape(-1, *images.shape[2:])))
        tokens = tokens.view(2, len(index), *current32.shape[1:])
        token_error = (((tokens[0] - current32[index]) / scale) ** 2).mean() + \
            (((tokens[1] - goal32[index]) / scale) ** 2).mean()
        return head(tokens[0], tokens[1]), token_error

    def errors() -> tuple[float, float]:
        """(head logit MSE, token MSE) over the samples, against fp32."""
        parts = []
        with torch.no_grad():
            for i in range(0, count, batch):
                logits, token_error = logits_of(np.arange(i, min(i + batch, count)))
                parts.append((F.mse_loss(logits, target[i:i + batch]).item(), token_error.item() / 2))
        logit, token = np.mean(parts, axis=0)
        return float(logit), float(token)

    before = errors()
    optimizer = torch.optim.Adam(mirror.parameters(), lr=settings.finetune_lr)
    per_epoch = count // batch
    total = settings.finetune_epochs * per_epoch
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, max(1, total))
    order = np.random.default_rng(settings.finetune_seed)
    for epoch in range(settings.finetune_epochs):
        shuffled = order.permutation(count)
        running = 0.0
        for k in range(per_epoch):
            index = np.sort(shuffled[k * batch:(k + 1) * batch])
            logits, token_error = logits_of(index)
            loss = F.mse_loss(logits, target[index]) + settings.finetune_token_weight * token_error
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            running += float(loss.detach())
        say(f"int8 fine-tuning epoch {epoch + 1}/{settings.finetune_epochs}: loss {running / max(1, per_epoch):.4f}")
    after = errors()
    rounded, rounding = None, ""
    if settings.weight_rounding == "learned":  # of the fine-tuned weights
        rounded, learned = learn_rounding(mirror, frames.images(), settings, say)
        rounding = learned.summary()
    mirror.save(qdq, rounded)
    return FinetuneResult(settings.finetune_epochs, count, total, before[0], after[0], before[1], after[1],
                          time.monotonic() - began, rounding)
