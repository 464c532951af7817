"""The step contract the control loop relies on, written once: every bundle's runner and the
simulation's expert satisfy it (tests/runtime/test_bundles.py checks each against it)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class StepPolicy(Protocol):
    """A decider the loop steps: views in, three heads' logits out, one period at a time."""

    @property
    def views(self) -> tuple[str, ...]:
        """The cameras a step needs, in the order the policy reads them."""

    @property
    def streams(self) -> tuple[str, ...]:
        """The camera streams ``prepare`` takes: the views (and, with oracle grounding, their masks)."""

    @property
    def oracle(self) -> bool:
        """True when the target's masks come from the simulator (grounding.source=oracle)."""

    has_goal: bool

    def set_goal(self, goal_views: Mapping[str, np.ndarray], prompt: str | None = None) -> None:
        """The goal views (and, for grounded policies, the prompt) every step compares against."""

    def prepare(self, images: Mapping[str, np.ndarray]) -> Any:
        """One step's camera images as the policy's input (raises ValueError for missing views)."""

    def infer(self, views: Any) -> np.ndarray:
        """(3, 3) logits: per head (x, y, yaw), classes negative / none / positive."""

    def at_goal(self) -> bool:
        """The bundle's own goal check where it has one (grounding.goal_check), else False."""

    def restart(self) -> None:
        """Forget what earlier steps left behind; the goal is kept."""

    def reset_counts(self) -> None:
        """Count steps (and fp32 fallback steps) from here."""
