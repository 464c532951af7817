"""Real token errors of a frozen encoder, as training noise for a head that must keep its decisions.

``lm-train --int8-noise K`` adds K times one such error to each training view's tokens; the errors
themselves are measured elsewhere (``training.int8_noise``: lm-export's static-int8 encoder against
the fp32 one), so this package needs no exporter.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ErrorBank:
    """Centred int8-minus-fp32 tokens, one row per view image (M, C, H, W), and where they came from."""

    errors: torch.Tensor
    calibration_samples: int
    error_samples: int
    method: str

    def rms(self, token_std: torch.Tensor) -> float:
        """The errors' rms in the head's token standard deviations."""
        return float(((self.errors / token_std.view(1, -1, 1, 1)) ** 2).mean().sqrt())

    def draw(self, like: torch.Tensor) -> torch.Tensor:
        """One bank row for each view of ``like`` (B, V, C, H, W), drawn with torch's global generator."""
        rows = torch.randint(0, len(self.errors), (like.shape[0] * like.shape[1],))
        return self.errors[rows].view(like.shape)
