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
class ExportConfig:
    # ONNX opset of the exported graphs.
    opset: int = 18
    parity: ParityConfig = field(default_factory=ParityConfig)

    def __post_init__(self) -> None:
        if not 17 <= self.opset <= 23:
            raise ValueError(f"opset {self.opset} is outside 17..23, which this exporter supports")
