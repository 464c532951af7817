"""``lm-export``'s tunable numbers, loaded from ``configs/export.yaml``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from configs.schema import In, checked


@dataclass(frozen=True)
@checked("parity")
class ParityConfig:
    # Random inputs on which onnxruntime must agree with PyTorch.
    samples: Annotated[int, In(ge=1, le=10_000)] = 8
    # Largest allowed |logit difference| between onnxruntime and PyTorch.
    max_abs_logit_diff: Annotated[float, In(gt=0)] = 1e-4
    # Seed of the random inputs.
    seed: int = 0
    # onnxruntime threads for the checks (0 = its default).
    threads: Annotated[int, In(ge=0, le=256, zero="onnxruntime's default")] = 0



@dataclass(frozen=True)
@checked("grounding")
class GroundingExportConfig:
    # Grounded SAM2 bundles: the detector's input size (height, width); views are resized to it.
    detector_size: Annotated[tuple[int, int], In(ge=32, le=4096, each=True, unit="px")] = (480, 640)
    # Token ids of the prompt the detector graph takes ([CLS] ... . [SEP], padded).
    text_length: Annotated[int, In(ge=4, le=512)] = 32
    # Detector parity: largest |box| and |logit| difference of agreeing queries, and the share of
    # queries that must agree (top-k ties may swap a few proposals; the set of boxes must match).
    detector_tolerance: Annotated[float, In(gt=0)] = 5e-3
    detector_min_query_agreement: Annotated[float, In(gt=0, le=1)] = 0.95



#: Encoders that --precision int8 quantizes statically (QDQ, calibrated: CNNs) and dynamically (transformers).
STATIC_ENCODERS = ("resnet18",)
DYNAMIC_ENCODERS = ("dinov2-s",)
#: Static QDQ activation calibrations (quantization.method, lm-bench --calibration-method).
CALIBRATION_METHODS = ("minmax", "entropy", "percentile")
WEIGHT_ROUNDINGS = ("nearest", "learned")


@dataclass(frozen=True)
@checked("quantization")
class QuantizationConfig:
    # --precision int8 / fp16: checks on held-out calibration samples that the bundle must pass.
    min_feature_cosine: Annotated[float, In(gt=0, le=1)] = 0.99
    min_action_agreement: Annotated[float, In(gt=0, le=1)] = 0.99
    # Samples read from the calibration data (each: current views + goal views), and the share held out.
    samples: Annotated[int, In(ge=2, le=100_000)] = 200
    holdout: Annotated[float, In(gt=0, lt=1)] = 0.5
    # Activation-range calibration of static QDQ: minmax, entropy or percentile; images per batch.
    method: Annotated[str, In(choices=CALIBRATION_METHODS)] = "minmax"
    batch: Annotated[int, In(ge=1, le=4096)] = 8
    # percentile calibration: the percentile of |activation| that becomes the top of the int8 range.
    percentile: Annotated[float, In(gt=50, le=100)] = 99.999
    # minmax and percentile: images whose activations onnxruntime holds at once (~33 MB each at
    # 224x224); entropy holds them all (13.5 GB for the default 200 samples at 224x224).
    chunk_images: Annotated[int, In(ge=1, le=100_000)] = 64
    # Also try a dynamic-int8 head; it is kept only if the bundle still passes the checks.
    head: bool = False
    # Static int8 (ResNet18): epochs of quantization-aware fine-tuning of the int8 weights on the
    # calibration samples (0 = the weights as rounded); Adam's learning rate; samples per step;
    # weight of the token error beside the head's logit error; seed of the sample order.
    finetune_epochs: Annotated[int, In(ge=0, le=10_000, zero="the weights as rounded")] = 2
    finetune_lr: Annotated[float, In(gt=0, lt=1e-3, why="it moves weights by about that much a step; int8 steps are ~1e-3")] = 3e-7
    finetune_batch: Annotated[int, In(ge=1, le=4096)] = 2
    finetune_token_weight: Annotated[float, In(ge=0)] = 0.1
    finetune_seed: int = 0
    # Static int8 (ResNet18): how each weight goes to its channel's int8 grid: "nearest" (as
    # onnxruntime rounds) or "learned" (per convolution, the up/down choices that best reproduce its
    # fp32 output on rounding_images calibration images: rounding_iterations Adam steps of
    # rounding_batch images at rounding_lr, seeded by rounding_seed; after any fine-tuning).
    weight_rounding: Annotated[str, In(choices=WEIGHT_ROUNDINGS)] = "nearest"
    rounding_images: Annotated[int, In(ge=1, le=100_000)] = 64
    rounding_iterations: Annotated[int, In(ge=1, le=1_000_000)] = 400
    rounding_batch: Annotated[int, In(ge=1, le=4096)] = 4
    rounding_lr: Annotated[float, In(gt=0, lt=1)] = 0.01
    rounding_seed: int = 0
    # int8: also ship the fp32 encoder, and step it instead wherever the int8 step's decision is a
    # near tie: one of its heads' two best logits are closer than this (0 = int8 alone, no fp32
    # graphs). The checks judge the bundle as it steps, and report how often it fell back.
    fallback_margin: Annotated[float, In(ge=0, zero="int8 alone, no fp32 graphs")] = 0.05
    # Static int8 (ResNet18): convolutions kept in fp32, the ones whose int8 alone costs the most
    # agreement with fp32 (each measured alone on up to sensitivity_samples calibration samples);
    # 0 = every convolution in int8, no sensitivity pass.
    fp32_layers: Annotated[int, In(ge=0, le=10_000, zero="every convolution in int8")] = 0
    sensitivity_samples: Annotated[int, In(ge=1, le=100_000)] = 32
    # Gates beside the agreement: the largest share of held-out samples that may step the fp32
    # fallback (above it the bundle has a second latency mode a budget must be sized for), and how
    # many times faster than the fp32 bundle the step, fallback included, must be (0 = unchecked).
    max_fallback_rate: Annotated[float, In(ge=0, le=1)] = 0.1
    min_speedup: Annotated[float, In(ge=0, zero="unchecked")] = 1.0
    # Steps timed (cycling over the held-out samples, each with its goal) for the reported p50 and p99.
    latency_runs: Annotated[int, In(ge=1, le=100_000)] = 60



@dataclass(frozen=True)
@checked("segmenter")
class SegmenterExportConfig:
    # lm-export --segmenter: views on which onnxruntime must agree with PyTorch, the largest
    # |logit difference| allowed, and the share of pixels whose mask (logit > 0) may differ.
    samples: Annotated[int, In(ge=1, le=10_000)] = 8
    max_abs_logit_diff: Annotated[float, In(gt=0)] = 1e-3
    max_pixel_disagreement: Annotated[float, In(ge=0, lt=1)] = 1e-4
    # Try a static-int8 segmenter, kept only when its masks' IoU with fp32's is at least
    # min_int8_iou and it runs faster than fp32 here; views its activation ranges come from.
    try_int8: bool = True
    min_int8_iou: Annotated[float, In(gt=0, le=1)] = 0.95
    int8_calibration_views: Annotated[int, In(ge=1, le=100_000)] = 32
    # A segmenter distilled from a teacher's labels (lm-train --labels) is refused when its IoU
    # against the teacher on held-out recordings is under this.
    min_teacher_iou: Annotated[float, In(ge=0, le=1)] = 0.8



@dataclass(frozen=True)
@checked("export")
class ExportConfig:
    # ONNX opset of the exported graphs.
    opset: Annotated[int, In(ge=17, le=23, why="the opsets this exporter supports")] = 18
    parity: ParityConfig = field(default_factory=ParityConfig)
    grounding: GroundingExportConfig = field(default_factory=GroundingExportConfig)
    quantization: QuantizationConfig = field(default_factory=QuantizationConfig)
    segmenter: SegmenterExportConfig = field(default_factory=SegmenterExportConfig)
