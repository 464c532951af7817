"""Poses round a target: the goal in front of it and a start in the thesis' parametrisation.

Kept apart from ``sim.world`` (which re-exports both) so that ``sim.procedural``'s randomised
worlds use them without importing the world files' loader, which itself makes randomised worlds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def goal_in_front(target: tuple[float, float, float], distance_m: float) -> tuple[float, float, float]:
    """The pose ``distance_m`` in front of a target's seat (along its yaw), facing it."""
    x, y, yaw = target
    return x + distance_m * math.cos(yaw), y + distance_m * math.sin(yaw), math.atan2(math.sin(yaw + math.pi),
                                                                                        math.cos(yaw + math.pi))


@dataclass(frozen=True)
class Start:
    radius_m: float
    approach_deg: float
    heading_deg: float
    pose: tuple[float, float, float]

    @property
    def label(self) -> str:
        return f"R{self.radius_m:g}_A{self.approach_deg:+g}_O{self.heading_deg:+g}"
