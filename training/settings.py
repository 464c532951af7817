"""``lm-train``'s tunable numbers; the defaults live in ``configs/train.yaml``."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainConfig:
    # Passes over the training samples; the best held-out epoch is kept.
    epochs: int = 30
    # Samples per optimiser step, and Adam's learning rate (the thesis: 8 and 1e-4).
    batch_size: int = 8
    lr: float = 1e-4
    # Share of the episodes held out to pick the checkpoint.
    holdout: float = 0.1
    # Use every N-th step of each episode (its last two steps always).
    stride: int = 1
    # Seed of the split, the sample order and the initial weights.
    seed: int = 0
    # Gaussian noise on the training tokens, in token standard deviations (0 = off).
    token_noise: float = 0.0
    # K times the static-int8 encoder's own token error (0 = off), measured on ``int8_noise_samples``
    # training samples after calibrating that encoder on ``int8_noise_calibrate`` others.
    int8_noise: float = 0.0
    int8_noise_calibrate: int = 40
    int8_noise_samples: int = 300

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.stride < 1:
            raise ValueError("epochs, batch_size and stride must be >= 1")
        if not 0 < self.lr < 1:
            raise ValueError(f"lr must be in (0, 1), not {self.lr}")
        if not 0 <= self.holdout < 1:
            raise ValueError(f"holdout must be in [0, 1), not {self.holdout}")
        if self.int8_noise_calibrate < 1 or self.int8_noise_samples < 1:
            raise ValueError("int8_noise_calibrate and int8_noise_samples must be >= 1")
