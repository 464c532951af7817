"""Planar kinematics of the mock robot, with Spot's command semantics.

A velocity command holds until its end time (sender stamp + TTL) and no longer; an expired or
too-distant command is rejected, as the robot rejects it. A displacement command moves by a
relative (dx, dy, dyaw) in the body frame at the time it arrived, and stops at its end time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.base import Command, CommandMode, UnsafeCommand, guard_command

#: Commands whose end time is further away than this are refused (Spot refuses distant ones).
MAX_COMMAND_HORIZON_S = 5.0


@dataclass
class Pose:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


def wrap_angle(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class PlanarBody:
    """Integrates body-frame commands; ``moving`` is False once the last command has expired."""

    def __init__(self, pose: Pose, max_linear: float = 1.0, max_angular: float = 1.5) -> None:
        self.pose = pose
        self.max_linear = max_linear
        self.max_angular = max_angular
        self.velocity = (0.0, 0.0, 0.0)
        self.end_time_s = 0.0
        self.mode = CommandMode.VELOCITY
        self._remaining = (0.0, 0.0, 0.0)
        self._frame_yaw = 0.0
        self.last_seq = -1
        self.last_sent_s = -math.inf
        self.rejected = 0
        self.expiries = 0
        self._last_t: float | None = None

    @property
    def moving(self) -> bool:
        return any(v != 0.0 for v in self.velocity)

    def command(self, command: Command, sent_s: float, now_s: float, seq: int = 0) -> bool:
        """Accept ``command``, stamped ``sent_s`` by its sender and received at ``now_s`` (wall
        clock); it ends at ``sent_s + ttl``. False when rejected: not finite or above the hard
        ceilings (``drivers.base.guard_command``), stamped no later than the last accepted command,
        expired or ending too far ahead. ``seq`` is the sender's number."""
        self.advance(now_s)
        try:
            command = guard_command(command)
        except UnsafeCommand:
            self.rejected += 1
            return False
        end = sent_s + command.ttl_s
        if (not math.isfinite(sent_s) or sent_s <= self.last_sent_s or end <= now_s
                or command.ttl_s > MAX_COMMAND_HORIZON_S or end - now_s > MAX_COMMAND_HORIZON_S):
            self.rejected += 1  # not finite, not newer than the last one (a replay or reordering), expired or too far
            return False
        self.last_seq, self.last_sent_s = seq, sent_s
        self.end_time_s = end
        self.mode = command.mode
        if command.mode == CommandMode.DISPLACEMENT:
            self._remaining = (command.x, command.y, command.yaw)
            self._frame_yaw = self.pose.yaw
            duration = max(end - now_s, 1e-3)
            self.velocity = (command.x / duration, command.y / duration, command.yaw / duration)
        else:
            vx, vy, wz = command.x, command.y, command.yaw
            linear = math.hypot(vx, vy)
            scale = min(1.0, self.max_linear / linear if linear else 1.0,
                        self.max_angular / abs(wz) if wz else 1.0)
            self.velocity = (vx * scale, vy * scale, wz * scale)
        return True

    def advance(self, now_s: float) -> None:
        """Integrate up to ``now_s``; stop at the end time of the last command."""
        if self._last_t is None:
            self._last_t = now_s
            return
        start, self._last_t = self._last_t, now_s
        if not self.moving:
            return
        until = min(now_s, self.end_time_s)
        dt = max(0.0, until - start)
        vx, vy, wz = self.velocity
        if dt > 0:
            if self.mode == CommandMode.DISPLACEMENT:
                self._integrate_displacement(dt)
            else:
                mid_yaw = self.pose.yaw + 0.5 * wz * dt
                self.pose.x += (vx * math.cos(mid_yaw) - vy * math.sin(mid_yaw)) * dt
                self.pose.y += (vx * math.sin(mid_yaw) + vy * math.cos(mid_yaw)) * dt
                self.pose.yaw = wrap_angle(self.pose.yaw + wz * dt)
        if now_s >= self.end_time_s:
            self.velocity = (0.0, 0.0, 0.0)
            self.expiries += 1

    def _integrate_displacement(self, dt: float) -> None:
        vx, vy, wz = self.velocity
        rx, ry, ryaw = self._remaining
        fx = min(abs(vx * dt), abs(rx)) * (1 if rx >= 0 else -1)
        fy = min(abs(vy * dt), abs(ry)) * (1 if ry >= 0 else -1)
        fyaw = min(abs(wz * dt), abs(ryaw)) * (1 if ryaw >= 0 else -1)
        c, s = math.cos(self._frame_yaw), math.sin(self._frame_yaw)
        self.pose.x += fx * c - fy * s
        self.pose.y += fx * s + fy * c
        self.pose.yaw = wrap_angle(self.pose.yaw + fyaw)
        self._remaining = (rx - fx, ry - fy, ryaw - fyaw)
        if all(abs(r) < 1e-9 for r in self._remaining):
            self.velocity = (0.0, 0.0, 0.0)

    def stop(self) -> None:
        self.velocity = (0.0, 0.0, 0.0)
