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
