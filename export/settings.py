"""``lm-export``'s tunable numbers, loaded from ``configs/export.yaml``."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ParityConfig:
    # Random inputs on which onnxruntime must agree with PyTorch.
    samples: int = 8
    # Largest allowed |logit difference| between onnxruntime and PyTorch.
    max_abs_logit_diff: float = 1e-4
    # Seed of the random inputs.
    seed: int = 0
    # onnxruntime threads for the checks (0 = its default).
    threads: int = 0

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise ValueError("parity.samples must be at least 1")
        if self.max_abs_logit_diff <= 0:
            raise ValueError("parity.max_abs_logit_diff must be positive")


@dataclass(frozen=True)
class GroundingExportConfig:
    # Grounded SAM2 bundles: the detector's input size (height, width); views are resized to it.
    detector_size: tuple[int, int] = (480, 640)
    # Token ids of the prompt the detector graph takes ([CLS] ... . [SEP], padded).
    text_length: int = 32
    # Detector parity: largest |box| and |logit| difference of agreeing queries, and the share of
    # queries that must agree (top-k ties may swap a few proposals; the set of boxes must match).
    detector_tolerance: float = 5e-3
    detector_min_query_agreement: float = 0.95

    def __post_init__(self) -> None:
        if min(self.detector_size) < 32:
            raise ValueError("grounding.detector_size must be at least 32x32")
        if self.text_length < 4:
            raise ValueError("grounding.text_length must be at least 4")
        if self.detector_tolerance <= 0 or not 0 < self.detector_min_query_agreement <= 1:
            raise ValueError("grounding.detector_tolerance must be positive and detector_min_query_agreement in (0, 1]")


#: Encoders that --precision int8 quantizes statically (QDQ, calibrated: CNNs) and dynamically (transformers).
STATIC_ENCODERS = ("resnet18",)
DYNAMIC_ENCODERS = ("dinov2-s",)
#: Static QDQ activation calibrations (quantization.method, lm-bench --calibration-method).
CALIBRATION_METHODS = ("minmax", "entropy", "percentile")
WEIGHT_ROUNDINGS = ("nearest", "learned")


@dataclass(frozen=True)
class QuantizationConfig:
    # --precision int8 / fp16: checks on held-out calibration samples that the bundle must pass.
    min_feature_cosine: float = 0.99
    min_action_agreement: float = 0.99
    # Samples read from the calibration data (each: current views + goal views), and the share held out.
    samples: int = 200
    holdout: float = 0.5
    # Activation-range calibration of static QDQ: minmax, entropy or percentile; images per batch.
    method: str = "minmax"
    batch: int = 8
    # percentile calibration: the percentile of |activation| that becomes the top of the int8 range.
    percentile: float = 99.999
    # minmax and percentile: images whose activations onnxruntime holds at once (~33 MB each at
    # 224x224); entropy holds them all (13.5 GB for the default 200 samples at 224x224).
    chunk_images: int = 64
    # Also try a dynamic-int8 head; it is kept only if the bundle still passes the checks.
    head: bool = False
    # Static int8 (ResNet18): epochs of quantization-aware fine-tuning of the int8 weights on the
    # calibration samples (0 = the weights as rounded); Adam's learning rate; samples per step;
    # weight of the token error beside the head's logit error; seed of the sample order.
    finetune_epochs: int = 2
    finetune_lr: float = 3e-7
    finetune_batch: int = 2
    finetune_token_weight: float = 0.1
    finetune_seed: int = 0
    # Static int8 (ResNet18): how each weight goes to its channel's int8 grid: "nearest" (as
    # onnxruntime rounds) or "learned" (per convolution, the up/down choices that best reproduce its
    # fp32 output on rounding_images calibration images: rounding_iterations Adam steps of
    # rounding_batch images at rounding_lr, seeded by rounding_seed; after any fine-tuning).
    weight_rounding: str = "nearest"
    rounding_images: int = 64
    rounding_iterations: int = 400
    rounding_batch: int = 4
    rounding_lr: float = 0.01
    rounding_seed: int = 0
    # int8: also ship the fp32 encoder, and step it instead wherever the int8 step's decision is a
    # near tie: one of its heads' two best logits are closer than this (0 = int8 alone, no fp32
    # graphs). The checks judge the bundle as it steps, and report how often it fell back.
    fallback_margin: float = 0.05
    # Static int8 (ResNet18): convolutions kept in fp32, the ones whose int8 alone costs the most
    # agreement with fp32 (each measured alone on up to sensitivity_samples calibration samples);
    # 0 = every convolution in int8, no sensitivity pass.
    fp32_layers: int = 0
    sensitivity_samples: int = 32
    # Gates beside the agreement: the largest share of held-out samples that may step the fp32
    # fallback (above it the bundle has a second latency mode a budget must be sized for), and how
    # many times faster than the fp32 bundle the step, fallback included, must be (0 = unchecked).
    max_fallback_rate: float = 0.1
    min_speedup: float = 1.0
    # Steps timed (cycling over the held-out samples, each with its goal) for the reported p50 and p99.
    latency_runs: int = 60

    def __post_init__(self) -> None:
        if not 0 < self.min_feature_cosine <= 1 or not 0 < self.min_action_agreement <= 1:
            raise ValueError("quantization.min_feature_cosine and min_action_agreement must be in (0, 1]")
        if self.samples < 2 or not 0 < self.holdout < 1:
            raise ValueError("quantization.samples must be >= 2 and quantization.holdout in (0, 1)")
        if self.method not in CALIBRATION_METHODS:
            raise ValueError(f"quantization.method must be {', '.join(CALIBRATION_METHODS[:-1])} or "
                             f"{CALIBRATION_METHODS[-1]}, not {self.method!r}")
        if not 50 < self.percentile <= 100:
            raise ValueError(f"quantization.percentile must be in (50, 100], not {self.percentile}")
        if self.batch < 1 or self.latency_runs < 1 or self.chunk_images < 1:
            raise ValueError("quantization.batch, latency_runs and chunk_images must be >= 1")
        if not 0 <= self.max_fallback_rate <= 1 or self.min_speedup < 0:
            raise ValueError(f"quantization.max_fallback_rate must be in [0, 1] (not {self.max_fallback_rate}) and "
                             f"min_speedup >= 0 (not {self.min_speedup})")
        if self.fp32_layers < 0 or self.sensitivity_samples < 1:
            raise ValueError(f"quantization.fp32_layers must be >= 0 (not {self.fp32_layers}) and "
                             f"sensitivity_samples >= 1 (not {self.sensitivity_samples})")
        if self.fallback_margin < 0:
            raise ValueError(f"quantization.fallback_margin must be >= 0 (0 = no fp32 fallback), not {self.fallback_margin}")
        if self.weight_rounding not in WEIGHT_ROUNDINGS:
            raise ValueError(f"quantization.weight_rounding must be nearest or learned, not {self.weight_rounding!r}")
        if min(self.rounding_images, self.rounding_iterations, self.rounding_batch) < 1 or not 0 < self.rounding_lr < 1:
            raise ValueError(f"quantization.rounding_images, rounding_iterations and rounding_batch must be >= 1 and "
                             f"rounding_lr in (0, 1), not {self.rounding_images}, {self.rounding_iterations}, "
                             f"{self.rounding_batch} and {self.rounding_lr}")
        if self.finetune_epochs < 0 or self.finetune_batch < 1:
            raise ValueError("quantization.finetune_epochs must be >= 0 and finetune_batch >= 1")
        if not 0 < self.finetune_lr < 1e-3 or self.finetune_token_weight < 0:
            raise ValueError(f"quantization.finetune_lr must be in (0, 1e-3) (it moves weights by about that much a "
                             f"step; int8 steps are ~1e-3), not {self.finetune_lr}; finetune_token_weight >= 0")


@dataclass(frozen=True)
class SegmenterExportConfig:
    # lm-export --segmenter: views on which onnxruntime must agree with PyTorch, the largest
    # |logit difference| allowed, and the share of pixels whose mask (logit > 0) may differ.
    samples: int = 8
    max_abs_logit_diff: float = 1e-3
    max_pixel_disagreement: float = 1e-4
    # Try a static-int8 segmenter, kept only when its masks' IoU with fp32's is at least
    # min_int8_iou and it runs faster than fp32 here; views its activation ranges come from.
    try_int8: bool = True
    min_int8_iou: float = 0.95
    int8_calibration_views: int = 32

    def __post_init__(self) -> None:
        if self.samples < 1 or self.max_abs_logit_diff <= 0 or not 0 <= self.max_pixel_disagreement < 1:
            raise ValueError("segmenter: samples >= 1, max_abs_logit_diff > 0, max_pixel_disagreement in [0, 1)")
        if not 0 < self.min_int8_iou <= 1 or self.int8_calibration_views < 1:
            raise ValueError("segmenter: min_int8_iou in (0, 1], int8_calibration_views >= 1")


@dataclass(frozen=True)
class ExportConfig:
    # ONNX opset of the exported graphs.
    opset: int = 18
    parity: ParityConfig = field(default_factory=ParityConfig)
    grounding: GroundingExportConfig = field(default_factory=GroundingExportConfig)
    quantization: QuantizationConfig = field(default_factory=QuantizationConfig)
    segmenter: SegmenterExportConfig = field(default_factory=SegmenterExportConfig)

    def __post_init__(self) -> None:
        if not 17 <= self.opset <= 23:
            raise ValueError(f"opset {self.opset} is outside 17..23, which this exporter supports")
