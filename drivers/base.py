"""The one robot interface the control loop uses; Spot, Zenoh and the mock implement it.

A driver delivers the newest frame of each camera with its capture stamp, sends motion commands
that expire by themselves after a TTL, and stops. ``stop()`` is idempotent, works in any state
and never raises, so every failure path of the loop can end in it.
"""

from __future__ import annotations

import abc
import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np


#: The four views every driver delivers and every bundle names, in the order they are stacked into
#: the policy's panorama: the front view (Spot's two front cameras stitched), left, right, back.
VIEWS = ("front", "left", "right", "back")


class DriverError(Exception):
    """Base of the two kinds of failure at the driver boundary."""


class RetryableDriverError(DriverError):
    """A transient failure (one lost RPC, a busy link): retry while the command TTL allows."""


class PersistentDriverError(DriverError):
    """The link or robot is gone or refuses us (lease lost, e-stopped, peer dead): stop."""


def target_stream(view: str) -> str:
    """The camera name under which a simulator publishes ``view``'s target mask (its oracle grounding)."""
    return f"{view}_target"


@dataclass(frozen=True)
class Frame:
    """One camera image and when it was captured."""

    # RGB (H, W, 3) or greyscale (H, W) uint8 image.
    image: np.ndarray
    # Capture time on this computer's wall clock (time.time()), converted from robot time.
    stamp_s: float
    # The camera's frame counter, to count drops.
    seq: int = 0


@dataclass
class FrameSet:
    """The newest frame of each camera at one instant; a camera may be missing."""

    frames: dict[str, Frame] = field(default_factory=dict)
    # Cameras whose newest frame could not be decoded, with the reason.
    invalid: dict[str, str] = field(default_factory=dict)

    def oldest_stamp_s(self) -> float | None:
        return min((f.stamp_s for f in self.frames.values()), default=None)


class CommandMode(str, enum.Enum):
    VELOCITY = "velocity"
    DISPLACEMENT = "displacement"


@dataclass(frozen=True)
class Command:
    """A motion command in the body frame.

    ``velocity``: (vx m/s, vy m/s, wz rad/s), held by the robot for ``ttl_s`` then dropped.
    ``displacement``: a relative move (dx m, dy m, dyaw rad) that must finish within ``ttl_s``.
    """

    mode: CommandMode
    x: float
    y: float
    yaw: float
    ttl_s: float

    @property
    def is_zero(self) -> bool:
        return self.x == 0.0 and self.y == 0.0 and self.yaw == 0.0

    @classmethod
    def zero(cls, ttl_s: float) -> "Command":
        return cls(CommandMode.VELOCITY, 0.0, 0.0, 0.0, ttl_s)


#: Hard ceilings on every motion command, whatever the settings say: a last-meter approach never
#: needs more (the defaults are 0.25 m/s and 0.35 rad/s; Spot itself walks at up to 1.6 m/s).
#: ``action:`` settings above them are refused; a command above them is scaled down to them.
MAX_LINEAR_SPEED = 0.5  # m/s
MAX_ANGULAR_SPEED = 1.0  # rad/s
MAX_STEP_M = 1.0  # one displacement move (m)
MAX_STEP_RAD = 1.0  # one displacement turn (rad)
MAX_COMMAND_TTL_S = 10.0


class UnsafeCommand(PersistentDriverError):
    """A command that no robot may be sent (a nan, an inf, a lifetime out of range)."""


def guard_command(command: Command) -> Command:
    """The last check before a command leaves for a robot: finite, a lifetime in (0, 10] s, and
    within the hard ceilings (a vector above them is scaled down as a whole, so it keeps its
    direction). Raises ``UnsafeCommand``; the loop and every driver call it."""
    values = (command.x, command.y, command.yaw, command.ttl_s)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
        raise UnsafeCommand(f"refused a command that is not finite: x={command.x!r} y={command.y!r} "
                            f"yaw={command.yaw!r} ttl={command.ttl_s!r}")
    if not 0 < command.ttl_s <= MAX_COMMAND_TTL_S:
        raise UnsafeCommand(f"refused a command with a lifetime of {command.ttl_s!r} s (allowed: (0, {MAX_COMMAND_TTL_S:g}] s)")
    linear_cap, angular_cap = ((MAX_LINEAR_SPEED, MAX_ANGULAR_SPEED) if command.mode == CommandMode.VELOCITY
                               else (MAX_STEP_M, MAX_STEP_RAD))
    linear = math.hypot(command.x, command.y)
    scale = min(1.0, linear_cap / linear if linear > 0 else 1.0,
                angular_cap / abs(command.yaw) if command.yaw else 1.0)
    if scale >= 1.0:
        return command
    return Command(command.mode, command.x * scale, command.y * scale, command.yaw * scale, command.ttl_s)


class RobotDriver(abc.ABC):
    """Lifecycle: ``with driver: ...`` connects and always stops and closes on the way out."""

    #: Camera names this driver delivers, in no particular order.
    cameras: tuple[str, ...] = ()

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the link; raise ``PersistentDriverError`` with a clear reason when impossible."""

    @abc.abstractmethod
    def latest_frames(self) -> FrameSet:
        """The newest frame of each camera, without waiting for new ones."""

    @abc.abstractmethod
    def send(self, command: Command) -> None:
        """Send one motion command; raise a ``DriverError`` when it cannot be sent."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Command zero velocity now. Idempotent; works in any state; never raises."""

    @abc.abstractmethod
    def link_ok(self) -> tuple[bool, str]:
        """Whether the robot is still there, and if not, why."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release every resource (sessions, leases); never raises."""

    def loop_started(self) -> None:
        """The control loop's first step is about to run: from now on it asks for frames every
        period, and a driver may treat a silence as a hung runtime (Spot: its e-stop lapses)."""

    def begin_episode(self) -> None:
        """An episode is about to start on a robot that stayed connected after the last one
        (lm-eval): take back what ``end_episode`` gave up. Raises ``PersistentDriverError``."""

    def end_episode(self) -> None:
        """An episode has ended and the robot stays connected for the next: stop it, and give up
        what only a moving robot needs (Spot: the lease). Never raises."""
        self.stop()

    def wait_for_frames(self, timeout_s: float, newer_than: float | None = None) -> bool:
        """Wait until every camera has delivered a frame (before the first step), with ``newer_than``
        one stamped after that time (this computer's clock: after a simulator moved the robot);
        False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            frames = self.latest_frames().frames
            if set(frames) >= set(self.cameras) and (
                    newer_than is None or all(frame.stamp_s > newer_than for frame in frames.values())):
                return True
            time.sleep(0.01 if newer_than is not None else 0.02)
        return False

    def goal_frames(self) -> FrameSet | None:
        """Goal views the robot itself can provide (the mock renders them); None for real robots."""
        return None

    def __enter__(self) -> "RobotDriver":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            self.close()
