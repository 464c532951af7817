# lm-eval and lm-collect settings, layered over configs/runtime.yaml (the loop they run): override
# any key of either file with --set section.key=value, e.g. --set expert.deadband_m=0.04.

expert:
  # The demonstration expert moves along an axis while the goal is further than this (m) ...
  deadband_m: 0.05
  # ... and turns while the heading error exceeds this (deg); both inside the strict tolerance.
  deadband_deg: 4.0

eval:
  # SR / OSR distance threshold (m): the relaxed translation tolerance.
  success_radius_m: 0.30
  # Wait after an episode before reading the final pose (s): the last command's TTL.
  settle_s: 0.7
  # Seconds to wait for the mock to report the reset pose and fresh frames.
  reset_timeout_s: 5.0

mask_noise:
  # Imperfect masks (sim/mask_noise.py): lm-eval --mask-noise turns them on in the mock's masks;
  # lm-train --recipe object-centric trains on them.
  enabled: false
  # Each view's mask eroded (negative) or dilated by up to this many pixels.
  max_morph_px: 3
  # Chance that a view's mask is dropped (the target "not found" there).
  drop_view_p: 0.1
  # Chance that a view gains a false blob, and the blob's largest radius (pixels).
  false_blob_p: 0.1
  false_blob_max_px: 12
  # Seed of the noise.
  seed: 0

# --ray (lm-eval, lm-label; pip install .[scale]): Ray tasks on the cluster RAY_ADDRESS names, or on
# a local instance on 127.0.0.1. CPUs and GPUs each task holds (num_gpus 1: a teacher per GPU), and
# how many tasks are submitted at once.
ray:
  num_cpus: 1.0
  num_gpus: 0.0
  max_in_flight: 64
