"""The mock robot as a driver: ``lm-mock-robot`` started as a process, reached over Zenoh.

The mock itself (renderer, kinematics, faults) is simulation and lives in ``sim/``; this is the
robot side of it, what ``lm-run --mock`` and ``lm-eval`` need: its settings, a process on a free
loopback port that is always stopped, and a ``ZenohRobot`` that owns that process. Nothing here
imports the simulator: the process boundary is the only link.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated
from pathlib import Path

from configs.loader import parse_triple
from configs.schema import In, checked
from drivers.base import DriverError, PersistentDriverError
from drivers.zenoh_link import WireField, ZenohConfig, check_fields, read_json_object
from drivers.zenoh_robot import ZenohRobot

#: The module that ``lm-mock-robot`` runs (``python -m``), so the launcher needs no installed script.
MOCK_MODULE = "sim.mock_robot"


@dataclass(frozen=True)
@checked("mock.start")
class StartSpec:
    """A start around the goal pose, as the thesis gives its start grids (sim/world.py)."""

    # R: metres from the goal position.
    radius_m: Annotated[float, In(gt=0, le=20, unit="m")] = 1.0
    # A: the approach angle from the target's front direction (0: straight out from the seat,
    # +-90: beside it).
    approach_deg: Annotated[float, In(ge=-180, le=180, unit="deg")] = 25.0
    # O: the heading from the goal heading (0: facing the target as at the goal, 180: away from it).
    heading_deg: Annotated[float, In(ge=-180, le=180, unit="deg")] = -135.0

    @property
    def values(self) -> tuple[float, float, float]:
        return self.radius_m, self.approach_deg, self.heading_deg


def start_overrides(text: str) -> list[str]:
    """``--start R,A,O`` (lm-run, lm-mock-robot, lm-mock-robot --spot) as the ``mock.start``
    settings it sets, whose rules then check it."""
    values = parse_triple(text, "--start", "R,A,O (m, deg, deg)")
    return [f"mock.start.{f.name}={value!r}" for f, value in zip(dataclasses.fields(StartSpec), values)]


@dataclass(frozen=True)
@checked("mock")
class MockConfig:
    """``mock:`` in configs/runtime.yaml: what ``lm-mock-robot`` publishes and where it starts."""

    # Frames per second the mock robot publishes per camera.
    rate_hz: Annotated[float, In(gt=0, le=120, unit="Hz")] = 15.0
    # Size (height, width) of the mock's camera images.
    image_size: Annotated[tuple[int, int], In(ge=16, le=4096, each=True, unit="px")] = (224, 224)
    # Seconds to wait for the mock robot to come up.
    start_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 30.0
    # The world lm-run --mock drives in (map1 ... map5, random:SEED, or a world YAML file): MAP 5, a new chair in
    # a new room, by default.
    world: Annotated[str, In(nonempty=True)] = "map5"
    # Where the first episode starts, as the thesis' starts are given around the world's goal pose
    # (lm-run --start R,A,O). The default has the chair behind the robot, to its side.
    start: StartSpec = field(default_factory=StartSpec)
    # A start pose in the world's own frame (x m, y m, yaw rad) instead of ``start``; null: ``start``.
    start_pose: tuple[float, float, float] | None = None
    # Steps of `lm-run --mock` when neither --steps nor loop.max_steps says otherwise.
    default_steps: Annotated[int, In(ge=1, le=10_000_000)] = 150
    # `lm-run --mock` lowers loop.rate_hz (not given, budget one period) to where the start-up
    # check's median step takes this share of the period: the mock's rendering shares the
    # cores, so its steps' tail is long (0: never).
    adapt_headroom: Annotated[float, In(ge=0, le=1, zero="never lower the rate", why="the share of the period a median step may take")] = 0.6


#: The highest episode number the mock's ``episode:K`` takes.
MAX_EPISODE = 1_000_000
#: ``sim/info``'s ``outcome``: how the mock scores the running episode (sim/mock_episodes.py),
#: as lm-run --mock reads it; besides these, ``strict`` and ``relaxed`` (booleans), their limits
#: (metres, degrees) and the start's ``label``.
OUTCOME_FIELDS = {
    "episode": WireField(int, 0, MAX_EPISODE), "world": WireField(str), "target": WireField(str),
    "translation_m": WireField(float, 0, 1e4), "rotation_deg": WireField(float, -180, 180),
    "path_m": WireField(float, 0, 1e7),
}
LIMIT_FIELD = WireField(float, 0, 1e3)


def read_outcome(payload: bytes) -> dict:
    """The episode outcome in a ``sim/info`` reply, checked against ``OUTCOME_FIELDS``; ValueError
    naming what is wrong."""
    info = read_json_object(payload, "the mock's sim/info")
    outcome = info.get("outcome")
    if not isinstance(outcome, dict):
        raise ValueError("the mock's sim/info has no outcome: is it an older lm-mock-robot?")
    what = "the mock's episode outcome"
    check_fields(outcome, OUTCOME_FIELDS, what)
    for name in ("strict", "relaxed"):
        if not isinstance(outcome.get(name), bool):
            raise ValueError(f"{what}: {name} is {str(outcome.get(name))[:40]!r}, not true or false")
    for name in ("strict_limits", "relaxed_limits"):
        limits = outcome.get(name)
        if not isinstance(limits, list) or len(limits) != 2:
            raise ValueError(f"{what}: {name} is not [metres, degrees]")
        for value in limits:
            LIMIT_FIELD.check(name, value)
    start = outcome.get("start")
    if not isinstance(start, dict) or not isinstance(start.get("label"), str):
        raise ValueError(f"{what} names no start")
    return outcome


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class MockRobotProcess:
    """``with MockRobotProcess(...) as mock: mock.endpoint`` -> a running mock robot."""

    def __init__(self, robot: str = "lastmeter/mock", rate_hz: float = 15.0,
                 image_size: tuple[int, int] = (224, 224), start_pose: tuple[float, float, float] | None = None,
                 faults: list[str] | None = None, extra_args: list[str] | None = None, world: str = "map1",
                 log_file: str | Path | None = None, start: tuple[float, float, float] | None = None) -> None:
        self.port = free_loopback_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.robot = robot
        args = [sys.executable, "-m", MOCK_MODULE, "--listen", self.endpoint, "--robot", robot,
                "--rate", str(rate_hz), "--image-size", f"{image_size[0]}x{image_size[1]}", "--world", world]
        if start_pose is not None:
            args.append("--start-pose=" + ",".join(str(v) for v in start_pose))  # "=": it may start with "-"
        elif start is not None:
            args.append("--start=" + ",".join(str(v) for v in start))
        for fault in faults or []:
            args += ["--fault", fault]
        self.args = args + list(extra_args or [])
        self.log_file = log_file
        self.process: subprocess.Popen | None = None

    def start(self) -> "MockRobotProcess":
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        if self.log_file is None:
            handle, name = tempfile.mkstemp(prefix="lm-mock-robot-", suffix=".log")
            os.close(handle)
            self.log_file = name
        with open(self.log_file, "w") as log:
            self.process = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env)
        return self

    def failure(self) -> str | None:
        """Why the mock exited, from the last line of its log; None while it runs."""
        if self.alive or self.process is None:
            return None
        lines = Path(self.log_file).read_text().strip().splitlines() if self.log_file else []
        return f"lm-mock-robot exited with code {self.process.returncode}" + (f": {lines[-1]}" if lines else "")

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill(self) -> None:
        if self.alive:
            self.process.kill()
            self.process.wait(5)

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)

    def __enter__(self) -> "MockRobotProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class MockFailed(PersistentDriverError):
    """lm-mock-robot exited before its link came up; the message is the reason from its log."""


class MockRobot(ZenohRobot):
    """``lm-mock-robot`` in a process of its own, driven over Zenoh on loopback; ``close`` stops it."""

    def __init__(self, zenoh: ZenohConfig, mock: MockConfig, cameras: tuple[str, ...], world: str = "map1",
                 target_masks: bool = False, say: Callable[[str], None] = lambda text: None,
                 extra_args: tuple[str, ...] = ()) -> None:
        self.process = MockRobotProcess(robot=zenoh.robot, rate_hz=mock.rate_hz, image_size=mock.image_size,
                                        start_pose=mock.start_pose, start=mock.start.values, world=world,
                                        extra_args=(["--target-masks"] if target_masks else []) + list(extra_args))
        self.say = say
        super().__init__(dataclasses.replace(zenoh, connect=(self.process.endpoint,)), cameras,
                         connect_timeout_s=mock.start_timeout_s)

    @property
    def endpoint(self) -> str:
        """Where the mock listens, for a second session (``lm-eval``'s own link to the simulator)."""
        return self.process.endpoint

    def connect(self) -> None:
        self.process.start()
        self.say(f"started lm-mock-robot on {self.endpoint}")
        try:
            super().connect()
        except DriverError:
            failure = self.process.failure()
            if failure:
                raise MockFailed(failure) from None
            raise

    def episode(self, timeout_s: float = 10.0) -> dict:
        """How the running episode stands, from the simulator (``sim/info``'s ``outcome``: its start,
        the distance and angle from the goal pose, the strict and relaxed criteria)."""
        import zenoh

        if self._session is None:
            raise DriverError("the mock is not connected")
        for reply in self._session.get(self.keys.sim_info, zenoh.handlers.FifoChannel(4), timeout=timeout_s):
            if reply.ok is not None:
                try:
                    return read_outcome(reply.ok.payload.to_bytes())
                except ValueError as exc:
                    raise DriverError(str(exc)) from None
        raise DriverError(f"the mock did not answer {self.keys.sim_info} within {timeout_s:g} s")

    def start_episode(self, index: int, timeout_s: float = 10.0) -> dict:
        """Put the mock at episode ``index``'s start over the simulator's side channel (no real robot
        has it), stopped, and wait until every camera has sent a frame rendered there."""
        if self._session is None:
            raise DriverError("the mock is not connected")
        self.stop()
        self._session.put(self.keys.fault, f"episode:{index}".encode())
        deadline = time.monotonic() + timeout_s
        while (outcome := self.episode(timeout_s)).get("episode") != index:
            if time.monotonic() > deadline:
                raise DriverError(f"the mock did not start episode {index} within {timeout_s:g} s")
            time.sleep(0.02)
        if self.wait_for_frames(max(0.0, deadline - time.monotonic()), newer_than=time.time()):
            return outcome
        raise DriverError(f"the mock sent no frames from episode {index}'s start within {timeout_s:g} s")

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.process.stop()
