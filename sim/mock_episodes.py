"""The mock robot's episodes: where each starts, the path it took, and how it ended.

``lm-run --mock`` runs episodes in one world: the first from ``mock.start`` (a test start around
the world's goal pose: the chair behind or beside the robot by default), later ones from the
world's other such test starts, spread over radii, angles and headings, or all from one
``--start``. The runtime asks for the next one over the simulator's side channel
(``episode:K`` on ``<robot>/sim/fault``: no real robot has it) and reads how the last one ended
from ``<robot>/sim/info``; the scoring (the thesis' strict and relaxed pose criteria) stays here,
in the simulation, and ``--plot FILE`` draws every episode's path over the room's plan when the
mock stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sim.metrics import RELAXED, STRICT, pose_error
from sim.world import Start, World, spread, start_at

#: Headings (deg from the goal's) at which the target is beside or behind the robot.
HARD_HEADING_DEG = 90.0
#: A path point is kept once the body moved this far (m) or turned this much (rad) since the last.
PATH_STEP_M = 0.01
PATH_STEP_RAD = math.radians(1.0)


def hard_starts(world: World, goal: tuple[float, float, float]) -> list[Start]:
    """The world's test starts with the target beside or behind the robot (|O| >= 90 deg), in the
    order ``sim.world.spread`` picks them: any first few cover the radii, angles and headings."""
    starts = [s for s in world.starts(goal, "test") if abs(s.heading_deg) >= HARD_HEADING_DEG]
    order: list[Start] = []
    for count in range(1, len(starts) + 1):  # spread's picks for k + 1 starts hold its picks for k
        order += [s for s in spread(starts, count) if s not in order]
    return order


def start_list(world: World, goal: tuple[float, float, float], start: tuple[float, float, float] | None,
               start_pose: tuple[float, float, float] | None, repeat: bool) -> list[Start]:
    """The episodes' starts: ``start_pose`` (the world's frame) for every episode; else ``start``
    (R, A, O) first and, unless ``repeat``, the world's other hard test starts after it."""
    if start_pose is not None:
        return [Start(math.nan, math.nan, math.nan, tuple(start_pose))]
    first = start_at(goal, *start)
    if repeat:
        return [first]
    return [first] + [s for s in hard_starts(world, goal) if s.pose != first.pose]


def start_label(start: Start) -> str:
    return "the given pose" if math.isnan(start.radius_m) else (
        f"R {start.radius_m:g} m, A {start.approach_deg:+g} deg, O {start.heading_deg:+g} deg")


@dataclass
class EpisodeLog:
    """The episodes so far: the one running, and each one's path (x, y, yaw) from its start."""

    starts: list[Start]
    goal: tuple[float, float, float]
    world: str = ""
    target: str = ""
    index: int = 0
    paths: list[list[tuple[float, float, float]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.paths = [[self.start.pose]]

    @property
    def start(self) -> Start:
        return self.starts[self.index % len(self.starts)]

    def begin(self, index: int) -> tuple[float, float, float]:
        """Episode ``index`` (its start: ``index`` modulo the number of starts); returns its start pose."""
        if index < 0:
            raise ValueError(f"episode {index} is negative")
        self.index = index
        self.paths.append([self.start.pose])
        return self.start.pose

    def record(self, pose: tuple[float, float, float]) -> None:
        last = self.paths[-1][-1]
        if (math.hypot(pose[0] - last[0], pose[1] - last[1]) >= PATH_STEP_M
                or abs(math.remainder(pose[2] - last[2], math.tau)) >= PATH_STEP_RAD):
            self.paths[-1].append(tuple(pose))

    def outcome(self, pose: tuple[float, float, float]) -> dict:
        """How the running episode stands at ``pose``: error from the goal pose and the two criteria."""
        error = pose_error(pose, self.goal)
        start = self.start
        path = self.paths[-1] + [tuple(pose)]
        return {
            "episode": self.index, "world": self.world, "target": self.target,
            "start": {"label": start_label(start), "pose": list(start.pose),
                      **({} if math.isnan(start.radius_m) else
                         {"R": start.radius_m, "A": start.approach_deg, "O": start.heading_deg})},
            "translation_m": error.translation_m, "rotation_deg": error.rotation_deg,
            "strict": error.within(STRICT), "relaxed": error.within(RELAXED),
            "strict_limits": list(STRICT), "relaxed_limits": list(RELAXED),
            "path_m": sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:])),
        }

    def plot(self, out: Path, world_name: str, plan: list[dict], target: tuple[float, float, float],
             final_pose: tuple[float, float, float]) -> Path | None:
        """Every episode's path over the room's plan (sim.plots); None without matplotlib."""
        from sim.plots import plot_paths

        episodes = []
        for number, path in enumerate(self.paths):
            end = path[-1] if number < len(self.paths) - 1 else tuple(final_pose)
            episodes.append({"path": [list(p) for p in path] + [list(end)],
                             "relaxed": pose_error(end, self.goal).within(RELAXED)})
        return plot_paths(out, f"{world_name}: lm-run --mock, {len(episodes)} episode(s)", episodes, self.goal,
                          target, plan)
