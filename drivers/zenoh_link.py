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
from typing import Annotated, Any

import cv2
import numpy as np

from configs.errors import UserError
from configs.schema import In, checked
from drivers.base import Command, CommandMode


@dataclass(frozen=True)
@checked("zenoh")
class ZenohConfig:
    """How to reach the robot over Zenoh. Loopback and no multicast scouting by default."""

    # Key prefix of this robot's topics.
    robot: Annotated[str, In(key=True)] = "lastmeter/mock"
    # Endpoints this process listens on (e.g. tcp/127.0.0.1:7448); empty = none.
    listen: tuple[str, ...] = ()
    # Endpoints this process connects to; change only these to run across machines.
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7448",)
    # Zenoh mode: peer or client.
    mode: Annotated[str, In(choices=("peer", "client"))] = "peer"
    # Lease of the transport link in ms: how fast a frozen (SIGSTOPed) peer is declared dead.
    link_lease_ms: Annotated[int, In(ge=100, le=600_000, unit="ms")] = 2000
    # Frame encoding on the wire: raw (rgb8/mono8) or jpeg.
    encoding: Annotated[str, In(choices=("raw", "jpeg"))] = "raw"
    # JPEG quality when encoding is jpeg.
    jpeg_quality: Annotated[int, In(ge=1, le=100)] = 80
    # Lifetime (s) of the zero-velocity command that ``stop()`` sends.
    stop_ttl_s: Annotated[float, In(gt=0, le=5, unit="s", why="the robot refuses a stop that has expired")] = 1.0
    # Seconds to wait for a simulated robot's goal views (``goal_frames``).
    goal_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 10.0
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
    runtime_user: Annotated[str, In(nonempty=True)] = "runtime"

    def __post_init__(self) -> None:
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


# -- what a message on the link may be ----------------------------------------------------------
# Each JSON message is checked against its limits before it is parsed (size, nesting) and its
# fields against their rules after (types, finite numbers, ranges), so that no payload, however
# made, raises anything but ValueError in the side that reads it.

#: The largest JSON message read (a command is about 120 bytes, a frame's attachment 90).
MAX_MESSAGE_BYTES = 4096
#: The deepest nesting of objects and lists read (the messages are flat objects).
MAX_JSON_DEPTH = 4
#: Digits an integer may have (a 400-digit number is no sequence number or stamp).
MAX_INT_DIGITS = 19


def _nesting(text: str) -> int:
    """The deepest nesting of ``[`` and ``{`` outside strings (a scan: no parser's recursion)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _integer(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"an integer of {len(text.lstrip('-'))} digits")
    return int(text)


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:20]} is not a finite number")
    return value


def _no_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def read_json_object(payload: bytes, what: str, max_bytes: int = MAX_MESSAGE_BYTES) -> dict[str, Any]:
    """A JSON object from the link, within the limits above; ``ValueError`` naming what is wrong."""
    if not isinstance(payload, (bytes, bytearray)):
        raise ValueError(f"{what} is {type(payload).__name__}, not bytes")
    if len(payload) > max_bytes:
        raise ValueError(f"{what} is {len(payload)} bytes, more than {max_bytes}")
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{what} is not UTF-8") from None
    if _nesting(text) > MAX_JSON_DEPTH:
        raise ValueError(f"{what} nests deeper than {MAX_JSON_DEPTH}")
    try:
        data = json.loads(text, parse_int=_integer, parse_float=_finite, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} is not JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what} is a JSON {type(data).__name__}, not an object")
    return data


@dataclass(frozen=True)
class WireField:
    """One field of a message: a number in a range, an integer in a range, or one of some strings."""

    kind: type
    low: float = -math.inf
    high: float = math.inf
    choices: tuple[str, ...] = ()

    def check(self, name: str, value: Any) -> None:
        if self.kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                wanted = f"one of {', '.join(self.choices)}" if self.choices else "text"
                raise ValueError(f"{name} is {str(value)[:40]!r}, not {wanted}")
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (self.kind is int and not isinstance(value, int)):
            raise ValueError(f"{name} is {str(value)[:40]!r}, not {'an integer' if self.kind is int else 'a finite number'}")
        if not (math.isfinite(value) and self.low <= value <= self.high):
            raise ValueError(f"{name} is {value!r}, outside [{self.low:g}, {self.high:g}]")


def check_fields(data: dict[str, Any], fields: dict[str, WireField], what: str) -> None:
    for name, rule in fields.items():
        if name not in data:
            raise ValueError(f"{what} has no {name}")
        rule.check(name, data[name])


#: ``cmd_vel``: the body-frame command (m, m, rad; or m/s, m/s, rad/s), its lifetime (s), the
#: sender's number and its wall-clock stamp (s). The ranges are the wire's, wider than any
#: command the runtime sends; the robot side's own ceilings (drivers/base.py) then apply.
COMMAND_FIELDS = {
    "mode": WireField(str, choices=tuple(m.value for m in CommandMode)),
    "x": WireField(float, -100, 100), "y": WireField(float, -100, 100), "yaw": WireField(float, -100, 100),
    "ttl": WireField(float, 0, 60), "seq": WireField(int, 0, 2**63 - 1), "stamp": WireField(float, 0, 1e11),
}
#: A frame's attachment: its sequence number, capture stamp (s), size (px) and encoding.
FRAME_FIELDS = {
    "seq": WireField(int, 0, 2**63 - 1), "stamp": WireField(float, -1e11, 1e11),
    "width": WireField(int, 1, 8192), "height": WireField(int, 1, 8192),
    "encoding": WireField(str, choices=("rgb8", "mono8", "jpeg")),
}
#: The largest frame attachment read.
MAX_ATTACHMENT_BYTES = 1024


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
        meta = read_json_object(attachment, "the attachment", MAX_ATTACHMENT_BYTES)
        check_fields(meta, FRAME_FIELDS, "the attachment")
    except ValueError as exc:
        raise ValueError(f"bad frame attachment ({exc})") from None
    width, height, encoding = meta["width"], meta["height"], meta["encoding"]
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
        (``read_json_object``'s limits, then ``COMMAND_FIELDS``)."""
        try:
            data = read_json_object(payload, "the message")
            check_fields(data, COMMAND_FIELDS, "the message")
        except ValueError as exc:
            raise ValueError(f"bad command message: {exc}") from None
        return cls(
            mode=data["mode"], x=float(data["x"]), y=float(data["y"]), yaw=float(data["yaw"]),
            ttl_s=float(data["ttl"]), seq=data["seq"], stamp_s=float(data["stamp"]),
            extra={k: v for k, v in data.items() if k not in {"mode", "x", "y", "yaw", "ttl", "seq", "stamp"}},
        )
