"""What both ends of a Zenoh robot link agree on: session config, key layout, message codecs.

Keys follow a layout that a ROS 2 bridge maps directly: ``<robot>/cam/<view>/image``,
``<robot>/cmd_vel``, ``<robot>/state/...``, ``<robot>/alive/<node>``. Metadata (sequence
number, capture stamp, size, encoding, TTL) travels in the attachment as JSON, so the payload
stays the raw image or nothing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from configs.errors import UserError
from drivers.base import Command, CommandMode


@dataclass(frozen=True)
class ZenohConfig:
    """How to reach the robot over Zenoh. Loopback and no multicast scouting by default."""

    # Key prefix of this robot's topics.
    robot: str = "lastmeter/mock"
    # Endpoints this process listens on (e.g. tcp/127.0.0.1:7448); empty = none.
    listen: tuple[str, ...] = ()
    # Endpoints this process connects to; change only these to run across machines.
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7448",)
    # Zenoh mode: peer or client.
    mode: str = "peer"
    # Lease of the transport link in ms: how fast a frozen (SIGSTOPed) peer is declared dead.
    link_lease_ms: int = 2000
    # Frame encoding on the wire: raw (rgb8/mono8) or jpeg.
    encoding: str = "raw"
    # JPEG quality when encoding is jpeg.
    jpeg_quality: int = 80
    # Lifetime (s) of the zero-velocity command that ``stop()`` sends.
    stop_ttl_s: float = 1.0
    # Seconds to wait for a simulated robot's goal views (``goal_frames``).
    goal_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ValueError(f"zenoh.mode must be peer or client, not {self.mode!r}")
        if self.encoding not in ("raw", "jpeg"):
            raise ValueError(f"zenoh.encoding must be raw or jpeg, not {self.encoding!r}")
        if not self.listen and not self.connect:
            raise ValueError("zenoh needs at least one listen or connect endpoint")


def session_config(config: ZenohConfig, listen: tuple[str, ...] | None = None):
    """A ``zenoh.Config`` that talks only to the given endpoints: no multicast, no gossip."""
    import zenoh

    zconf = zenoh.Config()
    zconf.insert_json5("mode", json.dumps(config.mode))
    zconf.insert_json5("scouting/multicast/enabled", "false")
    zconf.insert_json5("scouting/gossip/enabled", "false")
    zconf.insert_json5("listen/endpoints", json.dumps(list(config.listen if listen is None else listen)))
    zconf.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
    zconf.insert_json5("transport/link/tx/lease", str(int(config.link_lease_ms)))
    # Retry a not-yet-listening peer quickly: the mock robot takes a second or two to start.
    zconf.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}')
    return zconf


def open_session(config: ZenohConfig, listen: tuple[str, ...] | None = None):
    import zenoh

    try:
        return zenoh.open(session_config(config, listen))
    except zenoh.ZError as exc:
        raise UserError(f"cannot open a Zenoh session ({exc}): check zenoh.listen / zenoh.connect") from None


@dataclass(frozen=True)
class Keys:
    robot: str

    def image(self, view: str) -> str:
        return f"{self.robot}/cam/{view}/image"

    @property
    def cmd_vel(self) -> str:
        return f"{self.robot}/cmd_vel"

    @property
    def pose(self) -> str:
        return f"{self.robot}/state/pose"

    def alive(self, node: str) -> str:
        return f"{self.robot}/alive/{node}"

    @property
    def alive_any(self) -> str:
        return f"{self.robot}/alive/*"

    @property
    def goal(self) -> str:
        return f"{self.robot}/sim/goal"

    @property
    def fault(self) -> str:
        return f"{self.robot}/sim/fault"

    @property
    def sim_info(self) -> str:
        return f"{self.robot}/sim/info"


def encode_frame(image: np.ndarray, seq: int, stamp_s: float, encoding: str = "raw",
                 jpeg_quality: int = 80) -> tuple[bytes, bytes]:
    """(payload, attachment) for one RGB or greyscale uint8 image."""
    height, width = image.shape[:2]
    channels = 1 if image.ndim == 2 else image.shape[2]
    if encoding == "jpeg":
        bgr = image if channels == 1 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        payload, wire = data.tobytes(), "jpeg"
    else:
        payload, wire = np.ascontiguousarray(image).tobytes(), ("mono8" if channels == 1 else "rgb8")
    meta = {"seq": seq, "stamp": stamp_s, "width": width, "height": height, "encoding": wire}
    return payload, json.dumps(meta).encode()


def decode_frame(payload: bytes, attachment: bytes | None) -> tuple[np.ndarray, dict[str, Any]]:
    """Inverse of ``encode_frame``; raises ``ValueError`` naming what is wrong with a frame."""
    if attachment is None:
        raise ValueError("frame has no attachment")
    try:
        meta = json.loads(attachment)
        width, height, encoding = int(meta["width"]), int(meta["height"]), meta["encoding"]
        float(meta["stamp"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"bad frame attachment ({exc})") from None
    if encoding == "jpeg":
        image = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError("frame is not a decodable JPEG")
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif encoding in ("rgb8", "mono8"):
        channels = 3 if encoding == "rgb8" else 1
        expected = width * height * channels
        if len(payload) != expected:
            raise ValueError(f"frame has {len(payload)} bytes, {width}x{height} {encoding} needs {expected}")
        image = np.frombuffer(payload, np.uint8).reshape((height, width, 3) if channels == 3 else (height, width))
    else:
        raise ValueError(f"unknown frame encoding {encoding!r}")
    if image.shape[:2] != (height, width):
        raise ValueError(f"frame is {image.shape[1]}x{image.shape[0]}, attachment says {width}x{height}")
    return image, meta


@dataclass(frozen=True)
class CommandMessage:
    """``cmd_vel`` on the wire: a body-frame command with its TTL, sequence number and stamp."""

    mode: str
    x: float
    y: float
    yaw: float
    ttl_s: float
    seq: int
    stamp_s: float
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, command: Command, seq: int, stamp_s: float) -> "CommandMessage":
        """The wire message of a driver command, numbered ``seq`` and stamped ``stamp_s`` (wall clock)."""
        return cls(command.mode.value, command.x, command.y, command.yaw, command.ttl_s, seq, stamp_s)

    def to_command(self) -> Command:
        """The driver command this message carries; ``ValueError`` for a mode no driver knows."""
        return Command(CommandMode(self.mode), self.x, self.y, self.yaw, self.ttl_s)

    def encode(self) -> bytes:
        return json.dumps({
            "mode": self.mode, "x": self.x, "y": self.y, "yaw": self.yaw,
            "ttl": self.ttl_s, "seq": self.seq, "stamp": self.stamp_s, **self.extra,
        }).encode()

    @classmethod
    def decode(cls, payload: bytes) -> "CommandMessage":
        data = json.loads(payload)
        return cls(
            mode=str(data["mode"]), x=float(data["x"]), y=float(data["y"]), yaw=float(data["yaw"]),
            ttl_s=float(data["ttl"]), seq=int(data["seq"]), stamp_s=float(data["stamp"]),
            extra={k: v for k, v in data.items() if k not in {"mode", "x", "y", "yaw", "ttl", "seq", "stamp"}},
        )
