"""The demonstration expert: it knows the goal pose and emits the policy's discrete actions.

It stands in for the thesis' GraphNav expert: the per-axis sign of the goal's offset in the
body frame, with dead-bands inside the strict success tolerance (20 cm, 5 deg), so it stops
(class [1, 1, 1]) where a successful episode ends. It has the ``Policy`` interface the control
loop uses, so it runs through the same loop, supervisor and robot link as a bundle.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from drivers.base import VIEWS
from runtime.actions import command_for
from runtime.manifest import STOP_ACTION
from runtime.preprocess import require_views
from sim.kinematics import PlanarBody, Pose
from sim.settings import ExpertConfig, SimConfig


def expert_classes(pose: tuple[float, float, float], goal: tuple[float, float, float],
                   config: ExpertConfig) -> tuple[int, int, int]:
    """Class per head (0 negative, 1 none, 2 positive) that moves ``pose`` toward ``goal``."""
    x, y, yaw = pose
    dx_world, dy_world = goal[0] - x, goal[1] - y
    c, s = math.cos(yaw), math.sin(yaw)
    forward, left = c * dx_world + s * dy_world, -s * dx_world + c * dy_world
    turn = math.degrees(math.atan2(math.sin(goal[2] - yaw), math.cos(goal[2] - yaw)))

    def sign_class(value: float, deadband: float) -> int:
        return 2 if value > deadband else 0 if value < -deadband else 1

    return sign_class(forward, config.deadband_m), sign_class(left, config.deadband_m), sign_class(turn, config.deadband_deg)


def classes_to_logits(classes: tuple[int, int, int]) -> np.ndarray:
    logits = np.zeros((1, 3, 3), np.float32)
    for head, cls in enumerate(classes):
        logits[0, head, cls] = 10.0
    return logits


@dataclass
class ExpertPolicy:
    """Decides from the true pose (``pose_source()``), not from the images it is handed."""

    goal_pose: tuple[float, float, float]
    pose_source: Callable[[], tuple[float, float, float]]
    config: ExpertConfig
    views: tuple[str, ...] = VIEWS
    image_size: tuple[int, int] = (224, 224)
    has_goal: bool = True

    oracle: bool = False

    @property
    def providers(self) -> dict[str, str]:
        return {"encoder": "expert (ground-truth pose)"}

    @property
    def streams(self) -> tuple[str, ...]:
        return self.views

    def restart(self) -> None:
        """Nothing to forget: each decision comes from the current pose alone."""

    def at_goal(self) -> bool:
        """The expert stops by its own decisions (two stops in a row), not by a goal check."""
        return False

    def reset_counts(self) -> None:
        """Nothing counted: the expert has no fallback."""

    def set_goal(self, goal_views: Mapping[str, np.ndarray], prompt: str | None = None) -> None:
        self.has_goal = True

    def prepare(self, images: Mapping[str, np.ndarray]):
        require_views(images, self.views)
        return images

    def infer(self, views) -> np.ndarray:
        return classes_to_logits(expert_classes(self.pose_source(), self.goal_pose, self.config))


def rollout(start: tuple[float, float, float], config: SimConfig,
            decide: Callable[[int, tuple[float, float, float]], tuple[int, int, int]], max_steps: int = 1000):
    """Any decider driving the mock's kinematics one control period at a time, without transport.

    ``decide(step, pose)`` gives the classes to act on. Yields ``(step, stamp_s, pose, classes,
    command)`` per decision; ``command`` is None for the decision that ends the episode
    (``stop_after`` consecutive stops), as the runtime's supervisor ends it.
    """
    body = PlanarBody(Pose(*start))
    period = config.loop.period_s
    stamp = 0.0
    body.advance(stamp)
    stops = 0
    for step in range(max_steps):
        pose = (body.pose.x, body.pose.y, body.pose.yaw)
        classes = decide(step, pose)
        stops = stops + 1 if classes == STOP_ACTION else 0
        if stops >= config.safety.stop_after:
            yield step, stamp, pose, classes, None
            return
        command = command_for(classes, config.action)
        yield step, stamp, pose, classes, command
        body.command(command, stamp, stamp, seq=step + 1)
        stamp += period
        body.advance(stamp)


def expert_rollout(start: tuple[float, float, float], goal: tuple[float, float, float], config: SimConfig,
                   max_steps: int = 1000):
    """The expert's ``rollout`` from ``start`` to ``goal``."""
    return rollout(start, config, lambda step, pose: expert_classes(pose, goal, config.expert), max_steps)


def simulate_expert(start: tuple[float, float, float], goal: tuple[float, float, float], config: SimConfig,
                    max_steps: int = 1000) -> list[tuple[float, float, float]]:
    """The expert's path from ``start``: the nDTW reference."""
    return [pose for _, _, pose, _, _ in expert_rollout(start, goal, config, max_steps)]
