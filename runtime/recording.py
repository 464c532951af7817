"""MCAP recordings of runs and demonstrations, readable in Foxglove and by ``lm-train``.

One file per episode: every view as ``foxglove.CompressedImage`` (JPEG) on ``/cam/<view>``, the
goal views on ``/goal/<view>``, the ground-truth pose as ``foxglove.PoseInFrame`` on ``/pose``
where known, and JSON channels for the decisions (``/decision``: logits, classes), the commands
sent (``/cmd_vel``), the per-stage latencies (``/latency``) and safety events (``/safety``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from configs.errors import UserError
from configs.loader import check_input_file

JSON_CHANNELS = ("/decision", "/cmd_vel", "/latency", "/safety", "/episode")


def _file_descriptor_set(message_class) -> bytes:
    """The FileDescriptorSet of a protobuf message and its dependencies (MCAP's protobuf schema)."""
    from google.protobuf import descriptor_pb2

    seen, files = set(), descriptor_pb2.FileDescriptorSet()

    def add(file_descriptor):
        if file_descriptor.name in seen:
            return
        seen.add(file_descriptor.name)
        for dependency in file_descriptor.dependencies:
            add(dependency)
        proto = descriptor_pb2.FileDescriptorProto()
        file_descriptor.CopyToProto(proto)
        files.file.append(proto)

    add(message_class.DESCRIPTOR.file)
    return files.SerializeToString()


def _nanos(seconds: float) -> int:
    return int(seconds * 1e9)


class EpisodeRecorder:
    """Writes one episode; use as a context manager, or call ``close``."""

    def __init__(self, path: str | Path, jpeg_quality: int = 90, metadata: Mapping[str, str] | None = None) -> None:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
        from mcap.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="lastmeter")
        self.jpeg_quality = jpeg_quality
        self._image_schema = self._writer.register_schema(
            name="foxglove.CompressedImage", encoding="protobuf", data=_file_descriptor_set(CompressedImage))
        self._pose_schema = self._writer.register_schema(
            name="foxglove.PoseInFrame", encoding="protobuf", data=_file_descriptor_set(PoseInFrame))
        self._json_schema = self._writer.register_schema(name="lastmeter.Json", encoding="jsonschema",
                                                         data=json.dumps({"type": "object"}).encode())
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        if metadata:
            self._writer.add_metadata("lastmeter", {k: str(v) for k, v in metadata.items()})

    def _channel(self, topic: str, schema: int, encoding: str) -> int:
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding=encoding, schema_id=schema)
            self._seq[topic] = 0
        return self._channels[topic]

    def _write(self, topic: str, schema: int, encoding: str, data: bytes, stamp_s: float) -> None:
        channel = self._channel(topic, schema, encoding)
        self._seq[topic] += 1
        self._writer.add_message(channel_id=channel, log_time=_nanos(stamp_s), publish_time=_nanos(stamp_s),
                                 data=data, sequence=self._seq[topic])

    def image(self, topic: str, image: np.ndarray, stamp_s: float, frame_id: str, lossless: bool = False) -> None:
        """One image as ``foxglove.CompressedImage``: JPEG, or PNG with ``lossless`` (masks)."""
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        bgr = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        fmt = "png" if lossless else "jpeg"
        params = [] if lossless else [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        ok, encoded = cv2.imencode(f".{fmt.replace('jpeg', 'jpg')}", bgr, params)
        if not ok:
            raise ValueError(f"{fmt.upper()} encoding failed")
        message = CompressedImage(data=encoded.tobytes(), format=fmt, frame_id=frame_id)
        message.timestamp.FromNanoseconds(_nanos(stamp_s))
        self._write(topic, self._image_schema, "protobuf", message.SerializeToString(), stamp_s)

    def views(self, prefix: str, images: Mapping[str, np.ndarray], stamp_s: float) -> None:
        for view, image in images.items():
            self.image(f"/{prefix}/{view}", image, stamp_s, view)

    def pose(self, pose: tuple[float, float, float], stamp_s: float, frame_id: str = "world") -> None:
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

        message = PoseInFrame(frame_id=frame_id)
        message.timestamp.FromNanoseconds(_nanos(stamp_s))
        message.pose.position.x, message.pose.position.y = pose[0], pose[1]
        message.pose.orientation.w, message.pose.orientation.z = math.cos(pose[2] / 2), math.sin(pose[2] / 2)
        self._write("/pose", self._pose_schema, "protobuf", message.SerializeToString(), stamp_s)

    def json(self, topic: str, payload: Mapping[str, Any], stamp_s: float) -> None:
        self._write(topic, self._json_schema, "json", json.dumps(payload).encode(), stamp_s)

    def step(self, step_record, frames, stamp_s: float, pose: tuple[float, float, float] | None = None) -> None:
        """Everything of one control-loop step (``runtime.loop.StepRecord`` and its frame set)."""
        self.views("cam", {v: f.image for v, f in frames.frames.items()}, stamp_s)
        self.json("/decision", {"step": step_record.index, "logits": step_record.logits,
                                "classes": list(step_record.classes) if step_record.classes else None}, stamp_s)
        command = step_record.command
        if command is not None:
            self.json("/cmd_vel", {"mode": command.mode.value, "x": command.x, "y": command.y, "yaw": command.yaw,
                                   "ttl": command.ttl_s}, stamp_s)
        self.json("/latency", {**step_record.timings_ms, "frame_age": step_record.frame_age_ms}, stamp_s)
        if step_record.details:
            self.json("/safety", {"events": step_record.details}, stamp_s)
        if pose is not None:
            self.pose(pose, stamp_s)

    def grounding(self, grounding, stamp_s: float) -> None:
        """A grounded step: every detection, the box followed per view, and the masks (``/mask/<view>``).

        Recorded so that mis-segmentations can be counted afterwards, as in the thesis' Section 5.3.
        """
        def box(det):
            return None if det is None else {"box": list(det.box), "score": det.score}

        self.json("/grounding", {
            "found": bool(grounding.features.found),
            "object_box": list(grounding.features.box),
            "chosen": {view: box(det) for view, det in grounding.boxes.items()},
            "detections": {view: [box(d) for d in dets] for view, dets in grounding.detections.items()},
        }, stamp_s)
        for view, mask in grounding.masks.items():
            if mask is not None:
                self.image(f"/mask/{view}", mask.astype(np.uint8) * 255, stamp_s, view, lossless=True)

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> "EpisodeRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class RecordedEpisode:
    """An episode read back: per step the views and the decision; the goal views; poses."""

    path: Path
    goal: dict[str, np.ndarray] = field(default_factory=dict)
    steps: list[dict[str, np.ndarray]] = field(default_factory=list)
    classes: list[tuple[int, int, int] | None] = field(default_factory=list)
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    topics: set[str] = field(default_factory=set)
    metadata: dict[str, str] = field(default_factory=dict)


def _decode_jpeg(data: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint8:
        raise ValueError("an image message is not a JPEG of 8-bit pixels")
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def iter_messages(path: str | Path) -> Iterator[tuple[str, bytes, int]]:
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        reader = make_reader(handle)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            yield channel.topic, message.data, message.log_time


#: The largest episode read (one of lm-collect's is a few MB; an hour of lm-run --record ~1 GB).
MAX_EPISODE_BYTES = 8 << 30
#: A decision's classes: one per head, each 0 (negative), 1 (none) or 2 (positive).
DECISION_CLASSES = (0, 1, 2)


def decision_classes(data: bytes) -> tuple[int, int, int] | None:
    """The classes of a ``/decision`` message (None where the step held); ``ValueError`` naming what is wrong."""
    from drivers.zenoh_link import read_json_object

    decision = read_json_object(data, "a /decision message", 1 << 16)
    classes = decision.get("classes")
    if classes is None:
        return None
    if (not isinstance(classes, list) or len(classes) != 3
            or any(isinstance(c, bool) or c not in DECISION_CLASSES for c in classes)):
        raise ValueError(f"a /decision message has classes {str(classes)[:40]}, not three of 0, 1, 2")
    return tuple(classes)


@dataclass
class RecordedStep:
    """One control-loop step read back: its views (the ``/cam/*`` images before its decision, the
    ``<view>_target`` mask streams among them where recorded), the decision's classes and time, and
    the pose last recorded before it (None where the recording has none)."""

    index: int
    stamp_s: float
    views: dict[str, np.ndarray | None]
    classes: tuple[int, int, int] | None
    pose: tuple[float, float, float] | None


def read_episode(path: str | Path, decode_images: bool = True) -> RecordedEpisode:
    """Read an episode MCAP; the frames of step k are the ``/cam/*`` images before its decision.

    A file that is not a regular file of at most ``MAX_EPISODE_BYTES``, not an MCAP, or holds a
    message that does not decode (an image that is not a JPEG of 8-bit pixels, a decision that is
    not three classes, a pose that is not finite) is refused in one line naming the file."""
    path = check_input_file(path, "episode recording", MAX_EPISODE_BYTES)
    episode = RecordedEpisode(path, metadata=recording_metadata(path))
    for step in iter_steps(path, decode_images, into=episode):
        episode.steps.append(step.views)
        episode.classes.append(step.classes)
    return episode


def recording_metadata(path: str | Path) -> dict[str, str]:
    """The recording's metadata records (``lm-collect``: world, start, goal; ``lm-run``: model, robot, prompt)."""
    path = check_input_file(path, "episode recording", MAX_EPISODE_BYTES)

    def read() -> dict[str, str]:
        from mcap.reader import make_reader

        metadata: dict[str, str] = {}
        with open(path, "rb") as handle:
            for record in make_reader(handle).iter_metadata():
                metadata.update(record.metadata)
        return metadata

    return _refusing_unreadable(path, read)


def iter_steps(path: str | Path, decode_images: bool = True, into: RecordedEpisode | None = None) -> Iterator[RecordedStep]:
    """The recording's steps one at a time (an hour of ``lm-run --record`` does not fit in memory
    decoded); ``into`` also collects the goal views, the topics and every pose. Refuses what
    ``read_episode`` refuses, in the same line."""
    path = check_input_file(path, "episode recording", MAX_EPISODE_BYTES)
    steps = _iter_steps(path, decode_images, into if into is not None else RecordedEpisode(path))
    while True:
        step = _refusing_unreadable(path, lambda: next(steps, None))
        if step is None:
            return
        yield step


def _refusing_unreadable(path: Path, read):
    try:
        return read()
    except UserError:
        raise
    except Exception as exc:  # mcap's, protobuf's and our own ValueError: the file, not the code
        raise UserError(f"{path} is not a readable episode recording ({type(exc).__name__}: "
                        f"{str(exc)[:120]}): record it again with lm-collect") from None


def _iter_steps(path: Path, decode_images: bool, episode: RecordedEpisode) -> Iterator[RecordedStep]:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    pending: dict[str, np.ndarray | None] = {}
    pose, index = None, 0
    for topic, data, stamp in iter_messages(path):
        episode.topics.add(topic)
        if topic.startswith("/cam/") or topic.startswith("/goal/"):
            view = topic.rsplit("/", 1)[-1]
            if not decode_images:
                image = None
            else:
                message = CompressedImage()
                message.ParseFromString(data)
                image = _decode_jpeg(message.data)
            if topic.startswith("/goal/"):
                episode.goal[view] = image
            else:
                pending[view] = image
        elif topic == "/decision":
            yield RecordedStep(index, stamp / 1e9, pending, decision_classes(data), pose)
            pending, index = {}, index + 1
        elif topic == "/pose":
            message = PoseInFrame()
            message.ParseFromString(data)
            q = message.pose.orientation
            pose = (message.pose.position.x, message.pose.position.y, 2 * math.atan2(q.z, q.w))
            if not all(math.isfinite(v) for v in pose):
                raise ValueError(f"a /pose message is {pose}, not finite")
            episode.poses.append(pose)
