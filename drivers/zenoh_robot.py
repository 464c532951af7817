"""A robot reached over Zenoh: latest-frame-only camera buffers, TTL'd commands, liveliness.

Each camera has its own ``RingChannel(1)`` subscriber: Zenoh's threads keep overwriting it with
the newest frame while the loop infers, so the loop never reads a queue of stale frames.
Commands go out express at ``INTERACTIVE_HIGH`` priority: motion commands with congestion
control DROP (a dropped one expires on the robot after its TTL), stops through a publisher of
their own with BLOCK, so that a stop is never dropped under load. The robot's liveliness token
tells, within milliseconds of its process dying, that the link is gone.
"""

from __future__ import annotations

import logging
import threading
import time

from drivers.base import Command, Frame, FrameSet, PersistentDriverError, RobotDriver, guard_command
from drivers.zenoh_link import CommandMessage, Keys, ZenohConfig, decode_frame, open_session

log = logging.getLogger(__name__)


class ZenohRobot(RobotDriver):
    """Driver for any robot that speaks lastmeter's Zenoh key layout (the mock, a ROS 2 bridge)."""

    def __init__(self, config: ZenohConfig, cameras: tuple[str, ...], node: str = "runtime",
                 robot_node: str = "robot", connect_timeout_s: float = 10.0) -> None:
        self.config = config
        self.cameras = tuple(cameras)
        self.keys = Keys(config.robot)
        self.node = node
        self.robot_node = robot_node
        self.connect_timeout_s = connect_timeout_s
        self._session = None
        self._subscribers: dict = {}
        self._latest: dict[str, Frame] = {}
        self._invalid: dict[str, str] = {}
        self._publisher = None
        self._stop_publisher = None
        self._token = None
        self._alive_sub = None
        self._robot_alive = False
        self._lost_reason = ""
        self._seq = 0
        self._lock = threading.Lock()
        self.frames_received = {view: 0 for view in self.cameras}

    def __str__(self) -> str:
        return f"ZenohRobot({self.config.robot} via {', '.join(self.config.connect or self.config.listen)})"

    def connect(self) -> None:
        import zenoh

        self._session = open_session(self.config)
        for view in self.cameras:
            self._subscribers[view] = self._session.declare_subscriber(
                self.keys.image(view), zenoh.handlers.RingChannel(1)
            )
        self._publisher = self._session.declare_publisher(
            self.keys.cmd_vel, express=True, priority=zenoh.Priority.INTERACTIVE_HIGH,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._stop_publisher = self._session.declare_publisher(
            self.keys.cmd_vel, express=True, priority=zenoh.Priority.INTERACTIVE_HIGH,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._token = self._session.liveliness().declare_token(self.keys.alive(self.node))
        # Ask until the robot's token answers; only then subscribe to its changes (a liveliness
        # subscriber declared before the link is up may miss the token's arrival).
        deadline = time.monotonic() + self.connect_timeout_s
        while time.monotonic() < deadline:
            replies = self._session.liveliness().get(self.keys.alive(self.robot_node), timeout=0.5)
            if any(reply.ok is not None for reply in replies):
                self._alive_sub = self._session.liveliness().declare_subscriber(
                    self.keys.alive(self.robot_node), zenoh.handlers.FifoChannel(64), history=True
                )
                self._robot_alive = True
                return
            time.sleep(0.05)
        raise PersistentDriverError(
            f"no robot answered on {self.keys.alive(self.robot_node)} within {self.connect_timeout_s:g} s "
            f"(connect endpoints {list(self.config.connect)}): is it running?"
        )

    def _poll_liveliness(self) -> None:
        import zenoh

        if self._alive_sub is None:
            return
        while (sample := self._alive_sub.try_recv()) is not None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._robot_alive = True
            elif sample.kind == zenoh.SampleKind.DELETE and self._robot_alive:
                self._robot_alive = False
                self._lost_reason = f"robot liveliness token {sample.key_expr} disappeared"

    def link_ok(self) -> tuple[bool, str]:
        self._poll_liveliness()
        if self._session is None:
            return False, "not connected"
        return self._robot_alive, ("" if self._robot_alive else self._lost_reason or "robot not alive")

    def latest_frames(self) -> FrameSet:
        for view, subscriber in self._subscribers.items():
            sample = subscriber.try_recv()
            if sample is None:
                continue
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            try:
                image, meta = decode_frame(sample.payload.to_bytes(), attachment)
            except ValueError as exc:
                self._invalid[view] = str(exc)
                self._latest.pop(view, None)
                continue
            self._invalid.pop(view, None)
            self._latest[view] = Frame(image=image, stamp_s=float(meta["stamp"]), seq=int(meta["seq"]))
            self.frames_received[view] += 1
        return FrameSet(frames=dict(self._latest), invalid=dict(self._invalid))

    def _put(self, command: Command, publisher=None) -> None:
        publisher = publisher or self._publisher
        if publisher is None:
            raise PersistentDriverError("not connected")
        with self._lock:
            self._seq += 1
            message = CommandMessage.of(command, self._seq, time.time())
            try:
                publisher.put(message.encode())
            except Exception as exc:  # zenoh.ZError on a closed session
                raise PersistentDriverError(f"sending {self.keys.cmd_vel} failed: {exc}") from None

    def send(self, command: Command) -> None:
        self._put(guard_command(command))

    def stop(self) -> None:
        try:
            self._put(Command.zero(ttl_s=self.config.stop_ttl_s), self._stop_publisher)
        except Exception as exc:  # noqa: BLE001 - stop never raises
            log.warning("stop command not sent: %s", exc)

    def goal_frames(self, timeout_s: float | None = None) -> FrameSet | None:
        """Ask a simulated robot for the goal views it renders at the goal pose."""
        import zenoh

        if self._session is None:
            raise PersistentDriverError("not connected")
        frames: dict[str, Frame] = {}
        replies = self._session.get(f"{self.keys.goal}/*", zenoh.handlers.FifoChannel(16),
                                    timeout=self.config.goal_timeout_s if timeout_s is None else timeout_s,
                                    consolidation=zenoh.ConsolidationMode.NONE)
        for reply in replies:
            if reply.ok is None:
                continue
            sample = reply.ok
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            try:
                image, meta = decode_frame(sample.payload.to_bytes(), attachment)
            except ValueError:
                continue
            frames[str(sample.key_expr).rsplit("/", 1)[-1]] = Frame(image, float(meta["stamp"]), int(meta["seq"]))
        return FrameSet(frames=frames) if frames else None

    def close(self) -> None:
        # Undeclare everything before closing: a session with live declarations can hang at exit.
        for entity in [*self._subscribers.values(), self._alive_sub, self._publisher, self._stop_publisher, self._token]:
            if entity is None:
                continue
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - closing never raises
                pass
        self._subscribers = {}
        self._alive_sub = self._publisher = self._stop_publisher = self._token = None
        if self._session is not None:
            try:
                self._session.close()
            except Exception:  # noqa: BLE001
                pass
            self._session = None
