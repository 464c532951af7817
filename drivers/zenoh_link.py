"""What both ends of a Zenoh robot link agree on: session config, key layout, message codecs.

Keys follow a layout that a ROS 2 bridge maps directly: ``<robot>/cam/<view>/image``,
``<robot>/cmd_vel``, ``<robot>/state/...``, ``<robot>/alive/<node>``. Metadata (sequence
number, capture stamp, size, encoding, TTL) travels in the attachment as JSON, so the payload
stays the raw image or nothing.
"""

from __future__ import annotations

import json
import math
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
    # -- security, for a link over a network (docs/zenoh-security.md); off on loopback.
    # TLS (tls/HOST:PORT endpoints): the CA that signed the peers' certificates, and this side's
    # certificate and key (the listening side always; the connecting side too with tls_mutual).
    tls_root_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""
    # Mutual TLS: the listening side also checks the connecting side's certificate.
    tls_mutual: bool = False
    # User/password authentication: the user this side connects as, its password from the
    # environment variable password_env (never a config file); the listening side accepts the
    # "user:password" lines of users_file.
    user: str = ""
    password_env: str = "LASTMETER_ZENOH_PASSWORD"
    users_file: str = ""
    # Access control on the listening (robot) side: only runtime_user may send commands (cmd_vel,
    # sim/fault), subscribe and query; every other peer, authenticated or not, is denied all.
    access_control: bool = False
    runtime_user: str = "runtime"

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ValueError(f"zenoh.mode must be peer or client, not {self.mode!r}")
        if self.encoding not in ("raw", "jpeg"):
            raise ValueError(f"zenoh.encoding must be raw or jpeg, not {self.encoding!r}")
        if not self.listen and not self.connect:
            raise ValueError("zenoh needs at least one listen or connect endpoint")
        endpoints = (*self.listen, *self.connect)
        if any(e.startswith("tls/") for e in endpoints) and not self.tls_root_ca:
            raise ValueError("zenoh: tls/ endpoints need zenoh.tls_root_ca (the CA certificate that signed the peers')")
        if self.listen and any(e.startswith("tls/") for e in self.listen) and not (self.tls_certificate and self.tls_private_key):
            raise ValueError("zenoh: listening on tls/ needs zenoh.tls_certificate and zenoh.tls_private_key")
        if self.tls_mutual and not (self.tls_certificate and self.tls_private_key):
            raise ValueError("zenoh.tls_mutual needs this side's zenoh.tls_certificate and zenoh.tls_private_key")
        if self.access_control and not self.users_file:
            raise ValueError("zenoh.access_control tells peers apart by user: it needs zenoh.users_file (authentication)")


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
    for key, value in security_settings(config, listen).items():
        zconf.insert_json5(key, json.dumps(value))
    return zconf


def security_settings(config: ZenohConfig, listen: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The Zenoh config entries (path -> value) of ``config``'s TLS, authentication and access control."""
    import os

    out: dict[str, Any] = {}
    listening = bool(config.listen if listen is None else listen)
    if config.tls_root_ca:
        out["transport/link/tls/root_ca_certificate"] = config.tls_root_ca
        out["transport/link/tls/verify_name_on_connect"] = True
        out["transport/link/tls/enable_mtls"] = config.tls_mutual
        if config.tls_certificate:
            if listening:
                out["transport/link/tls/listen_certificate"] = config.tls_certificate
                out["transport/link/tls/listen_private_key"] = config.tls_private_key
            if config.tls_mutual:
                out["transport/link/tls/connect_certificate"] = config.tls_certificate
                out["transport/link/tls/connect_private_key"] = config.tls_private_key
    if config.user:
        password = os.environ.get(config.password_env, "")
        if not password:
            raise UserError(f"zenoh.user is {config.user!r} but ${config.password_env} is empty: export the password")
        out["transport/auth/usrpwd/user"] = config.user
        out["transport/auth/usrpwd/password"] = password
    if config.users_file:
        out["transport/auth/usrpwd/dictionary_file"] = config.users_file
    if config.access_control and listening:  # the robot side's rules; the runtime's link is TLS-verified
        out["access_control"] = robot_access_control(Keys(config.robot), config.runtime_user)
    return out


def robot_access_control(keys: "Keys", runtime_user: str) -> dict[str, Any]:
    """The robot side's rules: ``runtime_user`` may command, subscribe and query under the robot's
    prefix; the robot may answer and publish; everything else, from anyone else, is denied."""
    everything = [f"{keys.robot}/**"]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "runtime-commands", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
             "key_exprs": [keys.cmd_vel, keys.fault]},
            {"id": "runtime-reads", "messages": ["declare_subscriber", "query", "liveliness_token",
                                                  "declare_liveliness_subscriber", "liveliness_query"],
             "flows": ["ingress"], "permission": "allow", "key_exprs": everything},
            {"id": "robot-answers", "messages": ["put", "reply", "declare_subscriber", "declare_queryable",
                                                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
             "flows": ["egress"], "permission": "allow", "key_exprs": everything},
        ],
        "subjects": [{"id": "runtime", "usernames": [runtime_user]}],
        "policies": [{"rules": ["runtime-commands", "runtime-reads", "robot-answers"], "subjects": ["runtime"]}],
    }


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
        """A received message; ``ValueError`` naming what is wrong for anything but a well-formed one
        (not JSON, not an object, a field missing or of the wrong type, a number that is not finite)."""
        try:
            data = json.loads(payload)
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
            numbers = {key: data[key] for key in ("x", "y", "yaw", "ttl", "stamp")}
            for key, value in {**numbers, "seq": data["seq"]}.items():
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise ValueError(f"{key} is {value!r}, not a finite number")
            if not isinstance(data["mode"], str) or not isinstance(data["seq"], int):
                raise ValueError("mode must be a string and seq an integer")
        except (UnicodeDecodeError, json.JSONDecodeError, KeyError, ValueError) as exc:
            raise ValueError(f"bad command message: {type(exc).__name__}: {exc}") from None
        return cls(
            mode=data["mode"], x=float(numbers["x"]), y=float(numbers["y"]), yaw=float(numbers["yaw"]),
            ttl_s=float(numbers["ttl"]), seq=data["seq"], stamp_s=float(numbers["stamp"]),
            extra={k: v for k, v in data.items() if k not in {"mode", "x", "y", "yaw", "ttl", "seq", "stamp"}},
        )
