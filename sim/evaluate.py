"""Closed-loop evaluation with the thesis' protocol: bundle -> runtime -> Zenoh -> mock robot.

For every start of the world's grid, the mock is reset to the start pose, the control loop runs
the policy (or the expert) with the same supervisor as on the robot until it stops, and the
final pose is scored: strict / relaxed pose success, the target's centre of mass in the front
view, and SR, OSR, SPL, NE, TL, nDTW, SDTW against the expert's path from the same start.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.zenoh_link import Keys, ZenohConfig, open_session
from runtime.loop import ControlLoop
from sim.expert import simulate_expert
from sim.metrics import COM_REFERENCE_WIDTH_PX, EpisodeScore, com_success, score_episode, summarise
from sim.settings import SimConfig
from sim.world import Start

log = logging.getLogger(__name__)


class SimLink:
    """The evaluation's own link to the mock: true pose, resets, and scene information."""

    def __init__(self, endpoint: str, robot: str) -> None:
        import zenoh

        self.keys = Keys(robot)
        self.session = open_session(ZenohConfig(robot=robot, connect=(endpoint,)))
        self._pose = self.session.declare_subscriber(self.keys.pose, zenoh.handlers.RingChannel(1))
        self._last: dict | None = None

    def state(self, timeout_s: float = 5.0, fresh_s: float = 0.2) -> dict:
        """The mock's newest state: a new message if one comes within ``fresh_s``, else the last one."""
        start = time.monotonic()
        while True:
            sample = self._pose.try_recv()
            if sample is not None:
                self._last = json.loads(sample.payload.to_bytes())
                return self._last
            waited = time.monotonic() - start
            if self._last is not None and waited > fresh_s:
                return self._last
            if waited > timeout_s:
                raise TimeoutError("the mock robot publishes no pose")
            time.sleep(0.005)

    def episode_checks(self) -> dict:
        """What the robot recorded of the episode (SpotSimLink's); the mock keeps no such record."""
        return {}

    def pose(self) -> tuple[float, float, float]:
        state = self.state()
        return state["x"], state["y"], state["yaw"]

    def reset(self, pose: tuple[float, float, float], timeout_s: float) -> float:
        """Put the mock at ``pose``; returns the wall time once it reports being there."""
        self.session.put(self.keys.fault, f"reset:{pose[0]},{pose[1]},{pose[2]}".encode())
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.state()
            if math.hypot(state["x"] - pose[0], state["y"] - pose[1]) < 1e-6 and abs(state["yaw"] - pose[2]) < 1e-6:
                return state["stamp"]
            time.sleep(0.01)
        raise TimeoutError("the mock robot did not take the reset pose")

    def info(self) -> dict:
        for reply in self.session.get(self.keys.sim_info, timeout=10.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        raise TimeoutError("the mock robot did not answer sim/info")

    def close(self) -> None:
        self._pose.undeclare()
        self.session.close()


@dataclass
class EpisodeRecord:
    start: Start
    outcome: str
    reason: str
    steps: int
    duration_s: float
    path: list[tuple[float, float, float]]
    final_pose: tuple[float, float, float]
    score: EpisodeScore
    safety_stops: dict[str, int] = field(default_factory=dict)
    com_px: dict[str, list[float] | None] = field(default_factory=dict)
    # The loop's timing: steps over their budget, and each step's frame age and command round
    # trip (ms; summarised over the run by ``loop_summary``, not written per episode).
    deadline_misses: int = 0
    frame_age_ms: list[float] = field(default_factory=list)
    command_ms: list[float] = field(default_factory=list)
    # What a simulated robot recorded of the episode (SpotSimLink.episode_checks), where it can.
    checks: dict[str, Any] = field(default_factory=dict)
    # What the final alignment last said (runtime/alignment.py; "" for a policy without one): why a
    # stop went through or was given back to the head.
    alignment: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "start": {"R": self.start.radius_m, "A": self.start.approach_deg, "O": self.start.heading_deg,
                      "pose": list(self.start.pose)},
            "outcome": self.outcome, "reason": self.reason, "steps": self.steps, "duration_s": self.duration_s,
            "final_pose": list(self.final_pose), "path": [list(p) for p in self.path],
            "score": dataclasses.asdict(self.score), "safety_stops": self.safety_stops, **self.com_px,
            "deadline_misses": self.deadline_misses, **({"checks": self.checks} if self.checks else {}),
            **({"alignment": self.alignment} if self.alignment else {}),
        }


def run_episode(policy, driver, link: SimLink, config: SimConfig, start: Start,
                goal: tuple[float, float, float], on_step: Callable | None = None) -> EpisodeRecord:
    reset_at = link.reset(start.pose, config.eval.reset_timeout_s)
    # Wait for frames rendered at the start pose, so no step sees the previous episode's views.
    driver.wait_for_frames(config.eval.reset_timeout_s, newer_than=reset_at)
    policy.restart()  # a grounded policy follows the goal's boxes afresh
    path = [start.pose]

    def record(step_record):
        path.append(link.pose())
        if on_step:
            on_step(step_record)

    driver.begin_episode()
    loop = ControlLoop(policy, driver, config, on_step=record)
    try:
        result = loop.run()
    finally:
        driver.end_episode()  # stopped, and on a Spot the lease returned, whatever ended the episode
    time.sleep(config.eval.settle_s)  # the last command runs out its TTL
    info = link.info()
    checks = link.episode_checks()
    final = tuple(info["pose"])
    path.append(final)
    reference = simulate_expert(start.pose, goal, config)
    com = com_success(tuple(info["front_com_px"]) if info["front_com_px"] else None,
                      tuple(info["goal_front_com_px"]) if info["goal_front_com_px"] else None,
                      info["front_width_px"])
    score = score_episode(path, goal, config.eval.success_radius_m, reference=reference, com=com)
    scale = COM_REFERENCE_WIDTH_PX / info["front_width_px"]
    scaled = {key: [v * scale for v in info[key]] if info[key] else None for key in ("front_com_px", "goal_front_com_px")}
    return EpisodeRecord(start, result.outcome, result.reason, result.step_count, result.duration_s, path, final,
                         score, dict(result.safety_stops), scaled, result.deadline_misses,
                         [s.frame_age_ms for s in result.steps if s.frame_age_ms is not None],
                         [s.timings_ms["command"] for s in result.steps if "command" in s.timings_ms], checks,
                         getattr(getattr(policy, "alignment", None), "status", ""))


def loop_summary(records: list[EpisodeRecord]) -> dict[str, Any]:
    """The loop's timing over every episode of a run: steps, deadline misses, frame age and
    command round trip percentiles (ms); with a simulated Spot, what the robot recorded."""
    from runtime.report import percentiles

    summary: dict[str, Any] = {
        "steps": sum(r.steps for r in records), "deadline_misses": sum(r.deadline_misses for r in records),
        "frame_age_ms": percentiles([v for r in records for v in r.frame_age_ms]),
        "command_ms": percentiles([v for r in records for v in r.command_ms])}
    checked = [r.checks for r in records if r.checks]
    if checked:
        summary["robot"] = {"episodes": len(checked), "ended_stopped": sum(c["stopped"] for c in checked),
                            "lease_returned": sum(c["lease_returned"] for c in checked),
                            "velocity_after_stop": sum(c["velocity_after_stop"] for c in checked)}
    return summary


def format_loop_summary(summary: dict[str, Any]) -> str:
    """One line: the loop's misses and the p99s; then the robot's own record, where there is one."""
    def p99(key: str) -> str:
        value = summary[key]["p99"]
        return "-" if value is None else f"{value:.0f} ms"

    line = (f"loop: {summary['steps']} steps, {summary['deadline_misses']} deadline misses, frame age p99 "
            f"{p99('frame_age_ms')}, command round trip p99 {p99('command_ms')}")
    robot = summary.get("robot")
    if robot:
        line += (f"; the robot: {robot['ended_stopped']}/{robot['episodes']} episodes ended stopped, lease returned "
                 f"after {robot['lease_returned']}/{robot['episodes']}, {robot['velocity_after_stop']} velocity commands "
                 "accepted after a stop")
    return line


def evaluation_report(world_name: str, model: str, records: list[EpisodeRecord], goal, extra=None) -> dict[str, Any]:
    return {
        "world": world_name, "model": model, "goal_pose": list(goal),
        "summary": summarise([r.score for r in records]),
        "outcomes": {o: sum(r.outcome == o for r in records) for o in sorted({r.outcome for r in records})},
        "mean_steps": sum(r.steps for r in records) / max(1, len(records)),
        "mean_duration_s": sum(r.duration_s for r in records) / max(1, len(records)),
        "episodes": [r.to_dict() for r in records], **(extra or {}),
    }


def format_table(reports: list[dict[str, Any]]) -> str:
    """A table shaped like the thesis' Table 5.1: one column per run."""
    if not reports:
        return ""
    head = reports[0]
    rows = [
        ("T-20 cm, R-5 deg", "strict_pct", "{:.2f}%"), ("T-30 cm, R-10 deg", "relaxed_pct", "{:.2f}%"),
        ("CoM (90 px @ 640)", "com_pct", "{:.2f}%"), ("SR", "SR", "{:.2f}%"), ("OSR", "OSR", "{:.2f}%"),
        ("SPL", "SPL", "{:.2f}%"), ("NE (m)", "NE_m", "{:.3f}"), ("TL (m)", "TL_m", "{:.2f}"),
        ("nDTW", "nDTW", "{:.2f}%"), ("SDTW", "SDTW", "{:.2f}%"),
    ]
    names = [Path(r["model"]).name or r["model"] for r in reports]
    width = max(14, *(len(n) for n in names))
    lines = [f"{head['world']} ({head['summary'].get('episodes', 0)} episodes)".ljust(22) + "".join(n.rjust(width + 2) for n in names)]
    for label, key, fmt in rows:
        cells = [fmt.format(r["summary"].get(key, float("nan"))) for r in reports]
        lines.append(label.ljust(22) + "".join(c.rjust(width + 2) for c in cells))
    return "\n".join(lines)
