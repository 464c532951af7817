"""From the policy's classes to a motion command.

Class {0, 1, 2} of each head means {-1, 0, +1} along x, y and yaw. In ``velocity`` mode the
sign times the per-axis speed is a twist held for the TTL; in ``displacement`` mode it is one
relative move of the configured step. A twist above the limits is scaled down as a whole
vector, never clipped axis by axis, so the robot still moves in the direction the policy chose.
"""

from __future__ import annotations

import math

from drivers.base import Command, CommandMode
from runtime.manifest import ACTION_SIGNS
from runtime.settings import ActionConfig


def signs(classes: tuple[int, int, int]) -> tuple[int, int, int]:
    return tuple(ACTION_SIGNS[c] for c in classes)  # type: ignore[return-value]


def limit_twist(x: float, y: float, yaw: float, max_linear: float, max_angular: float) -> tuple[float, float, float]:
    """Scale (x, y, yaw) by one factor so |(x, y)| <= max_linear and |yaw| <= max_angular."""
    scale = 1.0
    linear = math.hypot(x, y)
    if linear > max_linear:
        scale = min(scale, max_linear / linear if linear else 1.0)
    if abs(yaw) > max_angular:
        scale = min(scale, max_angular / abs(yaw))
    return x * scale, y * scale, yaw * scale


def command_for(classes: tuple[int, int, int], config: ActionConfig) -> Command:
    sx, sy, syaw = signs(classes)
    if config.mode == CommandMode.DISPLACEMENT.value:
        return Command(CommandMode.DISPLACEMENT, sx * config.step_x, sy * config.step_y, syaw * config.step_yaw, config.step_time_s)
    x, y, yaw = limit_twist(sx * config.vx, sy * config.vy, syaw * config.wz, config.max_linear_speed, config.max_angular_speed)
    return Command(CommandMode.VELOCITY, x, y, yaw, config.ttl_s)
