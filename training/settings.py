"""``lm-train``'s tunable numbers; the defaults live in ``configs/train.yaml``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from configs.schema import In, checked
from runtime.geometry import RIGS


@dataclass(frozen=True)
@checked("recipe")
class RecipeConfig:
    """``recipe:``: lm-train --recipe object-centric (training/recipe.py)."""

    # Expert episodes collected before the first training, and the share of them in MAP 1.
    episodes: Annotated[int, In(ge=1, le=1_000_000)] = 360
    map1_share: Annotated[float, In(ge=0, le=1)] = 0.2
    # DAgger: rounds, the episodes each round rolls the current head out in, and the chance a
    # step that the expert acts instead.
    dagger_rounds: Annotated[int, In(ge=0, le=100)] = 2
    dagger_episodes: Annotated[int, In(ge=1, le=1_000_000)] = 160
    dagger_beta: Annotated[float, In(ge=0, le=1)] = 0.3
    # Chance a step of starting a random action burst, and the longest burst (steps).
    perturb_p: Annotated[float, In(ge=0, le=1)] = 0.06
    perturb_steps: Annotated[int, In(ge=1, le=1000)] = 4
    # Share of the collected episodes whose masks get mask_noise (configs/sim.yaml).
    noise_share: Annotated[float, In(ge=0, le=1)] = 0.5
    # Starts are drawn up to this far from the goal (m).
    start_radius_m: Annotated[float, In(gt=0, le=20, unit="m")] = 1.4
    # Longest episode (steps).
    max_steps: Annotated[int, In(ge=1, le=100_000)] = 160
    # Held-out randomised worlds the closed-loop selection drives in.
    holdout_worlds: Annotated[int, In(ge=1, le=100_000)] = 60
    # Epochs of the first training and of each DAgger round's retraining; batch and Adam's rate.
    epochs: Annotated[int, In(ge=1, le=100_000)] = 12
    round_epochs: Annotated[int, In(ge=1, le=100_000)] = 6
    batch_size: Annotated[int, In(ge=1, le=1_000_000)] = 256
    lr: Annotated[float, In(gt=0, lt=1)] = 5.0e-4
    # The head's MLP: units per hidden layer and Linear layers (the thesis: 1024 and 5).
    hidden_dim: Annotated[int, In(ge=1, le=65_536)] = 1024
    decoder_layers: Annotated[int, In(ge=1, le=64)] = 5
    # Size (height, width) of the rendered masks (the mock rig's cameras).
    image_size: Annotated[tuple[int, int], In(ge=16, le=4096, each=True, unit="px")] = (224, 224)
    # The cameras the head learns from: the mock's four (mock) or Spot's five body cameras made
    # into four views as the driver makes them (spot, sim/spot_rig.py; lm-train --rig spot), and
    # the size of each Spot camera's image there (a real Spot's are 480 x 640; the features do
    # not depend on it, so the recipe renders smaller).
    rig: Annotated[str, In(choices=RIGS)] = "mock"
    spot_image_size: Annotated[tuple[int, int], In(ge=16, le=4096, each=True, unit="px")] = (240, 320)
    # Worker processes for collection and rollouts.
    workers: Annotated[int, In(ge=1, le=256)] = 2
    seed: Annotated[int, In(ge=0, le=2**32 - 1)] = 0



@dataclass(frozen=True)
@checked("segmenter")
class SegmenterRecipeConfig:
    """``segmenter:``: lm-train --recipe segmenter (training/segmenter.py)."""

    # Randomised worlds rendered for training, the share of them that are MAP 1 (the training
    # room), and the robot poses rendered in each (the goal pose and random ones around it).
    worlds: Annotated[int, In(ge=1, le=1_000_000)] = 400
    map1_share: Annotated[float, In(ge=0, le=1)] = 0.1
    poses_per_world: Annotated[int, In(ge=1, le=10_000)] = 6
    # The share of the randomised training worlds whose target chair stands on a pedestal, chosen by
    # skipping seeds (the generator and the held-out worlds stay as they are; 0: as drawn, ~35%).
    pedestal_share: Annotated[float, In(ge=0, le=1, zero="as the worlds are drawn")] = 0.0
    # Poses are drawn up to this far from the goal (m), on the chair's side, any heading.
    pose_radius_m: Annotated[float, In(gt=0, le=20, unit="m")] = 1.6
    # Held-out randomised worlds whose renders select the epoch.
    holdout_worlds: Annotated[int, In(ge=1, le=100_000)] = 40
    # Size (height, width) of the renders and of the exported graph's input.
    image_size: Annotated[tuple[int, int], In(ge=16, le=4096, each=True, unit="px")] = (224, 224)
    # The cameras it learns from: the mock's (mock) or Spot's greyscale body cameras made into views
    # by the driver's stitching (spot; lm-train --recipe segmenter --rig spot), each camera's image
    # size there; the views are resized to image_size, as the runtime resizes them.
    rig: Annotated[str, In(choices=RIGS)] = "mock"
    spot_image_size: Annotated[tuple[int, int], In(ge=16, le=4096, each=True, unit="px")] = (240, 320)
    # Channels of the network's five levels (policy/segmenter.py).
    widths: Annotated[tuple[int, int, int, int, int], In(ge=1, le=4096, each=True)] = (8, 24, 48, 96, 160)
    # Training: epochs, views per step, AdamW's peak rate (one-cycle schedule), square crop (px).
    epochs: Annotated[int, In(ge=1, le=100_000)] = 24
    batch_size: Annotated[int, In(ge=1, le=1_000_000)] = 24
    lr: Annotated[float, In(gt=0, lt=1)] = 4.0e-3
    crop: Annotated[int, In(ge=32, le=4096, unit="px")] = 160
    # Half the training batches are shrunk by a factor drawn from [zoom_out, 1] before the crop,
    # as if the chairs stood farther away (1: never).
    zoom_out: Annotated[float, In(gt=0, le=1)] = 1.0
    # Fine-tuning on recordings (--init SEG.pt DATA...): share of the episodes held out.
    holdout_share: Annotated[float, In(gt=0, lt=1)] = 0.2
    workers: Annotated[int, In(ge=1, le=256)] = 2
    seed: Annotated[int, In(ge=0, le=2**32 - 1)] = 0
    # Distillation (--init SEG.pt --labels DIR): randomised worlds rendered to mix with the
    # teacher's labels (0: the labels alone), and the share of the recordings held out.
    label_render_worlds: Annotated[int, In(ge=0, le=1_000_000, zero="labels alone")] = 40
    label_holdout_share: Annotated[float, In(gt=0, lt=1)] = 0.2


@dataclass(frozen=True)
@checked("label")
class LabelConfig:
    """``label:``: lm-label, the teacher's labels of recorded frames (training/labels.py)."""

    # Label every N-th recorded step, and not one whose views differ from the last one labelled
    # by fewer grey levels than this on average (32x24 thumbnails: a robot holding still).
    stride: Annotated[int, In(ge=1, le=100_000)] = 5
    min_change: Annotated[float, In(ge=0, le=255)] = 2.0
    # A mask whose teacher score (the best box's) is under this is not trusted; a view where the
    # teacher found nothing is kept as a negative.
    min_score: Annotated[float, In(ge=0, le=1)] = 0.35
    # Against the same view one labelled frame before: the masks, centre on centre, overlap at
    # least this much (IoU), or the label is refused as a jump; a mask that appears or vanishes
    # away from the image's edge is a jump too.
    min_neighbour_iou: Annotated[float, In(ge=0, le=1)] = 0.3
    # Fewer mask pixels than this counts as no mask, for the jump check.
    min_pixels: Annotated[int, In(ge=0, le=1_000_000, unit="px")] = 20
    # Processes labelling at once (lm-label --workers; the teacher is built once in each).
    workers: Annotated[int, In(ge=1, le=256)] = 1


@dataclass(frozen=True)
@checked("train")
class TrainConfig:
    # Passes over the training samples; the best held-out epoch is kept.
    epochs: Annotated[int, In(ge=1, le=100_000)] = 30
    # Samples per optimiser step, and Adam's learning rate (the thesis: 8 and 1e-4).
    batch_size: Annotated[int, In(ge=1, le=1_000_000)] = 8
    lr: Annotated[float, In(gt=0, lt=1)] = 1e-4
    # Share of the episodes held out to pick the checkpoint.
    holdout: Annotated[float, In(ge=0, lt=1)] = 0.1
    # Use every N-th step of each episode (its last two steps always).
    stride: Annotated[int, In(ge=1, le=100_000)] = 1
    # Seed of the split, the sample order and the initial weights.
    seed: Annotated[int, In(ge=0, le=2**32 - 1)] = 0
    # Gaussian noise on the training tokens, in token standard deviations (0 = off).
    token_noise: Annotated[float, In(ge=0, le=100, zero="off")] = 0.0
    # K times the static-int8 encoder's own token error (0 = off), measured on ``int8_noise_samples``
    # training samples after calibrating that encoder on ``int8_noise_calibrate`` others.
    int8_noise: Annotated[float, In(ge=0, le=100, zero="off")] = 0.0
    int8_noise_calibrate: Annotated[int, In(ge=1, le=100_000)] = 40
    int8_noise_samples: Annotated[int, In(ge=1, le=1_000_000)] = 300
    # lm-train --recipe object-centric.
    recipe: RecipeConfig = field(default_factory=RecipeConfig)
    # lm-train --recipe segmenter.
    segmenter: SegmenterRecipeConfig = field(default_factory=SegmenterRecipeConfig)
    # lm-label.
    label: LabelConfig = field(default_factory=LabelConfig)
