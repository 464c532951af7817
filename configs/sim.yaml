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
