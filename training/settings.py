"""``lm-train``'s tunable numbers; the defaults live in ``configs/train.yaml``."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class RecipeConfig:
    """``recipe:``: lm-train --recipe object-centric (training/recipe.py)."""

    # Expert episodes collected before the first training, and the share of them in MAP 1.
    episodes: int = 360
    map1_share: float = 0.2
    # DAgger: rounds, the episodes each round rolls the current head out in, and the chance a
    # step that the expert acts instead.
    dagger_rounds: int = 2
    dagger_episodes: int = 160
    dagger_beta: float = 0.3
    # Chance a step of starting a random action burst, and the longest burst (steps).
    perturb_p: float = 0.06
    perturb_steps: int = 4
    # Share of the collected episodes whose masks get mask_noise (configs/sim.yaml).
    noise_share: float = 0.5
    # Starts are drawn up to this far from the goal (m).
    start_radius_m: float = 1.4
    # Longest episode (steps).
    max_steps: int = 160
    # Held-out randomised worlds the closed-loop selection drives in.
    holdout_worlds: int = 60
    # Epochs of the first training and of each DAgger round's retraining; batch and Adam's rate.
    epochs: int = 12
    round_epochs: int = 6
    batch_size: int = 256
    lr: float = 5.0e-4
    # Size (height, width) of the rendered masks.
    image_size: tuple[int, int] = (224, 224)
    # Worker processes for collection and rollouts.
    workers: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.episodes, self.holdout_worlds, self.epochs, self.batch_size, self.workers, self.max_steps) < 1:
            raise ValueError("recipe: episodes, holdout_worlds, epochs, batch_size, workers and max_steps must be >= 1")
        if self.dagger_rounds < 0 or self.dagger_episodes < 1 or self.round_epochs < 1 or self.perturb_steps < 1:
            raise ValueError("recipe: dagger_rounds >= 0, dagger_episodes, round_epochs and perturb_steps >= 1")
        for name in ("map1_share", "dagger_beta", "perturb_p", "noise_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"recipe.{name} must be in [0, 1]")
        if not 0 < self.lr < 1 or self.start_radius_m <= 0:
            raise ValueError("recipe: lr in (0, 1), start_radius_m > 0")


@dataclass(frozen=True)
class SegmenterRecipeConfig:
    """``segmenter:``: lm-train --recipe segmenter (training/segmenter.py)."""

    # Randomised worlds rendered for training, the share of them that are MAP 1 (the training
    # room), and the robot poses rendered in each (the goal pose and random ones around it).
    worlds: int = 400
    map1_share: float = 0.1
    poses_per_world: int = 6
    # Poses are drawn up to this far from the goal (m), on the chair's side, any heading.
    pose_radius_m: float = 1.6
    # Held-out randomised worlds whose renders select the epoch.
    holdout_worlds: int = 40
    # Size (height, width) of the renders and of the exported graph's input.
    image_size: tuple[int, int] = (224, 224)
    # Channels of the network's five levels (policy/segmenter.py).
    widths: tuple[int, int, int, int, int] = (8, 24, 48, 96, 160)
    # Training: epochs, views per step, AdamW's peak rate (one-cycle schedule), square crop (px).
    epochs: int = 24
    batch_size: int = 24
    lr: float = 4.0e-3
    crop: int = 160
    # Fine-tuning on recordings (--init SEG.pt DATA...): share of the episodes held out.
    holdout_share: float = 0.2
    workers: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.worlds, self.poses_per_world, self.holdout_worlds, self.epochs, self.batch_size, self.workers) < 1:
            raise ValueError("segmenter: worlds, poses_per_world, holdout_worlds, epochs, batch_size and workers must be >= 1")
        if not 0.0 <= self.map1_share <= 1.0 or not 0.0 < self.holdout_share < 1.0:
            raise ValueError("segmenter: map1_share in [0, 1], holdout_share in (0, 1)")
        if not 0 < self.lr < 1 or self.pose_radius_m <= 0 or self.crop < 32:
            raise ValueError("segmenter: lr in (0, 1), pose_radius_m > 0, crop >= 32")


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
    # lm-train --recipe object-centric.
    recipe: RecipeConfig = field(default_factory=RecipeConfig)
    # lm-train --recipe segmenter.
    segmenter: SegmenterRecipeConfig = field(default_factory=SegmenterRecipeConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.stride < 1:
            raise ValueError("epochs, batch_size and stride must be >= 1")
        if not 0 < self.lr < 1:
            raise ValueError(f"lr must be in (0, 1), not {self.lr}")
        if not 0 <= self.holdout < 1:
            raise ValueError(f"holdout must be in [0, 1), not {self.holdout}")
        if self.int8_noise_calibrate < 1 or self.int8_noise_samples < 1:
            raise ValueError("int8_noise_calibrate and int8_noise_samples must be >= 1")
