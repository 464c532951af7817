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


@dataclass(frozen=True)
class ExportConfig:
    # ONNX opset of the exported graphs.
    opset: int = 18
    parity: ParityConfig = field(default_factory=ParityConfig)
    grounding: GroundingExportConfig = field(default_factory=GroundingExportConfig)

    def __post_init__(self) -> None:
        if not 17 <= self.opset <= 23:
            raise ValueError(f"opset {self.opset} is outside 17..23, which this exporter supports")
