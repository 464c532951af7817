# lm-export settings. Override any key with --set key=value, e.g. --set parity.samples=16.

# ONNX opset of the exported graphs (TensorRT 8.6+ and onnxruntime 1.16+ read 17-20).
opset: 18

parity:
  # Random inputs on which onnxruntime must agree with PyTorch before a bundle is written.
  samples: 8
  # Largest allowed |logit difference| between onnxruntime and PyTorch, fp32.
  max_abs_logit_diff: 1.0e-4
  # Seed of the random inputs, so that a parity failure can be reproduced.
  seed: 0
  # Threads of the onnxruntime sessions used for the checks (0 = onnxruntime's default).
  threads: 0

grounding:
  # Grounded SAM2 bundles: input size [height, width] of the detector graph (the thesis ran 640x480).
  detector_size: [480, 640]
  # Length of the tokenized prompt the detector graph takes.
  text_length: 32
  # Detector parity: largest |box| / |logit| difference of agreeing queries, and the share of the
  # queries that must agree (a top-k tie may swap two proposals; the set of boxes must still match).
  detector_tolerance: 5.0e-3
  detector_min_query_agreement: 0.95

quantization:
  # lm-export --precision int8 (or fp16) refuses to write a bundle that fails these checks against
  # fp32 onnxruntime on held-out calibration samples: the encoder's feature cosine similarity
  # (the lowest over the samples) and the share of samples where all three heads agree.
  min_feature_cosine: 0.99
  min_action_agreement: 0.99
  # Samples (current views + their goal) read from --calibration, and the share held out for the checks.
  samples: 200
  holdout: 0.5
  # Static QDQ activation calibration: minmax, entropy or percentile; images per calibration batch.
  method: minmax
  batch: 8
  # percentile calibration: the percentile of |activation| that becomes the top of the int8 range.
  percentile: 99.999
  # minmax and percentile: images whose activations onnxruntime holds at once (~33 MB each at
  # 224x224); entropy holds them all (13.5 GB for the default 200 samples at 224x224).
  chunk_images: 64
  # Also try a dynamic-int8 head (kept only when the bundle with it still passes the checks).
  head: false
  # Static int8 (ResNet18): quantization-aware fine-tuning of the int8 weights on the calibration
  # samples, so that the head decides on the int8 tokens as on the fp32 ones (activation ranges
  # stay as calibrated, so the speed does not change). Epochs (0 = weights as rounded, no torch
  # training), Adam's learning rate (weights move by about that much a step), samples per step,
  # weight of the token error beside the logit error, seed of the sample order.
  finetune_epochs: 2
  finetune_lr: 3.0e-7
  finetune_batch: 2
  finetune_token_weight: 0.1
  finetune_seed: 0
  # Static int8 (ResNet18): how each weight is rounded to its channel's int8 grid. nearest: as
  # onnxruntime does. learned: per convolution, in graph order, the up/down choice of every weight
  # that best reproduces that convolution's fp32 output on rounding_images calibration images (its
  # input the int8 graph's own; AdaRound-like: rounding_iterations Adam steps of rounding_batch
  # images at rounding_lr, seeded by rounding_seed; after any fine-tuning). Scales, biases and
  # activation ranges stay as calibrated, so the speed does not change; a convolution whose learned
  # rounding does not beat the nearest one on those images keeps the nearest. Needs torch.
  weight_rounding: nearest
  rounding_images: 64
  rounding_iterations: 400
  rounding_batch: 4
  rounding_lr: 0.01
  rounding_seed: 0
  # Static int8 (ResNet18): keep this many convolutions in fp32, those whose int8 alone costs the
  # most agreement with fp32 (each measured alone through the fp32 head on up to
  # sensitivity_samples calibration samples, never the held-out ones); the manifest lists them
  # with every layer's cost. 0 = all in int8 and no sensitivity pass.
  fp32_layers: 0
  sensitivity_samples: 32
  # int8: the bundle also carries the fp32 encoder and steps it instead where the int8 step's
  # decision is a near tie: a head's two best logits closer than this margin. A near tie is where
  # int8's token error flips decisions. On trained ResNet18-uni heads at 224 this margin sent 2-4%
  # of MAP 2 steps to fp32 (a head trained with lm-train --int8-noise 4: 99.3% all-three agreement,
  # 98.7% alone); at 0.3 one of them stepped fp32 on 13-19% of its frames, above max_fallback_rate.
  # The checks judge the bundle as it steps and report the fallback rate; 0 = int8 alone.
  fallback_margin: 0.05
  # Gates beside the agreement: lm-export refuses an int8 bundle whose fallback ran on more than
  # this share of the held-out samples (each such step costs an int8 and an fp32 step: a second
  # latency mode), or whose step, fallback included, is not min_speedup times faster than the
  # fp32 bundle's, measured side by side at export (0 = no speed gate).
  max_fallback_rate: 0.1
  min_speedup: 1.0
  # Steps timed for the fp32 / low-precision latency in the report (p50 and p99), cycling over the
  # held-out samples, each with its own goal.
  latency_runs: 60

segmenter:
  # lm-export --segmenter: views on which onnxruntime must agree with PyTorch, the largest
  # |logit difference| allowed, and the share of pixels whose mask (logit > 0) may differ.
  samples: 8
  max_abs_logit_diff: 1.0e-3
  max_pixel_disagreement: 1.0e-4
  # Try a static-int8 segmenter, kept only when its masks' IoU with fp32's is at least
  # min_int8_iou and it runs faster than fp32 on the exporting machine (on CPUs without VNNI it
  # does not); views its activation ranges come from.
  try_int8: true
  min_int8_iou: 0.95
  int8_calibration_views: 32
  # A segmenter distilled from a teacher's labels (lm-train --labels) is refused when its IoU
  # against the teacher on held-out recordings is under this.
  min_teacher_iou: 0.8
