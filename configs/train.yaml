# lm-train settings (behaviour cloning, the thesis' defaults). Override any key with --set key=value
# (e.g. --set epochs=4) or its flag (--epochs 4), or a YAML file given with --config.

# Passes over the training samples; the best held-out epoch is kept.
epochs: 30
# Samples per optimiser step, and Adam's learning rate (the thesis: 8 and 1e-4).
batch_size: 8
lr: 1.0e-4
# Share of the episodes held out to pick the checkpoint (whole episodes, so no start leaks into both).
holdout: 0.1
# Use every N-th step of each episode (its last two steps always).
stride: 1
# Seed of the split, the order and the initial weights: the same seed, the same checkpoint.
seed: 0
# Gaussian noise on the training tokens, in token standard deviations (0 = off, the thesis).
token_noise: 0.0
# --int8-noise K: K times the static-int8 encoder's own token error (0 = off), measured on this many
# training samples after calibrating that encoder on this many others.
int8_noise: 0.0
int8_noise_calibrate: 40
int8_noise_samples: 300

# lm-train --recipe object-centric -o OUT.pt (training/recipe.py): randomised collection, training,
# DAgger rounds, selection on held-out randomised worlds. Never touches MAPs 2-5.
recipe:
  # Expert episodes before the first training, and the share of them in MAP 1 (the training room).
  episodes: 360
  map1_share: 0.2
  # DAgger rounds, the episodes each rolls the current head out in, and the chance a step that
  # the expert acts instead of the head.
  dagger_rounds: 2
  dagger_episodes: 160
  dagger_beta: 0.3
  # Chance a step of a random action burst (recovery states), and its longest length in steps.
  perturb_p: 0.06
  perturb_steps: 4
  # Share of the episodes whose masks get the mask_noise of configs/sim.yaml.
  noise_share: 0.5
  # Starts up to this far from the goal (m), and the longest episode (steps).
  start_radius_m: 1.4
  max_steps: 160
  # Held-out randomised worlds for the closed-loop checkpoint selection.
  holdout_worlds: 60
  # Epochs of the first training and of each round's retraining; batch size and Adam's rate.
  epochs: 12
  round_epochs: 6
  batch_size: 256
  lr: 5.0e-4
  # The head's MLP: units per hidden layer and Linear layers (the thesis: 1024 and 5).
  hidden_dim: 1024
  decoder_layers: 5
  # Size (height, width) of the rendered masks (the mock rig's cameras), and worker processes.
  image_size: [224, 224]
  # The cameras the head learns from: mock (the mock's four) or spot (Spot's five body cameras made
  # into four views as the driver makes them; lm-train --rig spot), and each Spot camera's image
  # size there (a real Spot's are 480 x 640; the features do not depend on it).
  rig: mock
  spot_image_size: [240, 320]
  workers: 2
  seed: 0

# lm-train --recipe segmenter -o OUT.pt (training/segmenter.py): the category segmenter of
# grounding.source=segmenter, trained on renders of randomised worlds. Never touches MAPs 2-5.
segmenter:
  # Randomised worlds rendered for training, the share of them that are MAP 1 (the training room),
  # and the robot poses rendered in each (the goal pose and random ones around it).
  worlds: 400
  map1_share: 0.1
  poses_per_world: 6
  # The share of the randomised training worlds whose target chair stands on a pedestal, chosen by
  # skipping seeds (the generator and the held-out worlds stay as they are; 0: as drawn, ~35%).
  pedestal_share: 0.0
  # Poses are drawn up to this far from the goal (m), on the chair's side, any heading.
  pose_radius_m: 1.6
  # Held-out randomised worlds whose renders select the epoch.
  holdout_worlds: 40
  # Size (height, width) of the renders and of the exported graph's input.
  image_size: [224, 224]
  # The cameras it learns from: mock, or spot (Spot's greyscale body cameras made into views by the
  # driver's stitching; lm-train --recipe segmenter --rig spot), and each camera's image size there;
  # the views are resized to image_size, as the runtime resizes them.
  rig: mock
  spot_image_size: [240, 320]
  # Channels of the network's five levels (policy/segmenter.py).
  widths: [8, 24, 48, 96, 160]
  # Epochs, views per step, AdamW's peak rate (one-cycle schedule), square training crop (px).
  epochs: 24
  batch_size: 24
  lr: 4.0e-3
  crop: 160
  # Half the batches shrunk by a factor from [zoom_out, 1] before the crop, as if the chairs
  # stood farther away (1: never).
  zoom_out: 1.0
  # Fine-tuning on recordings (--init SEG.pt DATA...): share of the episodes held out.
  holdout_share: 0.2
  workers: 2
  seed: 0
  # Distillation (--init SEG.pt --labels DIR): randomised worlds rendered to mix with the teacher's
  # labels (0: the labels alone), and the share of the recordings held out to select on.
  label_render_worlds: 40
  label_holdout_share: 0.2

# lm-label RECORDINGS -o DIR (training/labels.py): a teacher's masks of recorded frames.
label:
  # Label every N-th recorded step, and not one whose views differ from the last one labelled by
  # fewer grey levels than this on average (32x24 thumbnails: a robot holding still).
  stride: 5
  min_change: 2.0
  # A mask whose teacher score (the best box's) is under this is not trusted; a view where the
  # teacher found nothing is kept as a negative.
  min_score: 0.35
  # Against the same view one labelled frame before: the masks, centre on centre, overlap at least
  # this much (IoU), or the label is refused as a jump; so is a mask that appears or vanishes away
  # from the image's edge.
  min_neighbour_iou: 0.3
  # Fewer mask pixels than this counts as no mask, for the jump check.
  min_pixels: 20
  # Processes labelling at once (lm-label --workers).
  workers: 1

