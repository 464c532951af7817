"""MCAP recordings: a run through lm-run --record reads back with every channel present."""

import numpy as np
import pytest

from drivers.base import Command, CommandMode, Frame, FrameSet
from runtime.loop import StepRecord
from runtime.recording import EpisodeRecorder, iter_messages, read_episode

VIEWS = ("front", "left", "right", "back")


def frames(value):
    return FrameSet(frames={v: Frame(np.full((32, 48, 3), value + i, np.uint8), 1.0) for i, v in enumerate(VIEWS)})


def test_every_channel_is_written_and_read_back(tmp_path):
    path = tmp_path / "episode.mcap"
    with EpisodeRecorder(path, metadata={"world": "MAP 1"}) as recorder:
        recorder.views("goal", {v: np.zeros((32, 48, 3), np.uint8) for v in VIEWS}, 0.0)
        for step in range(3):
            record = StepRecord(index=step, stamp_s=1.0 + step, timings_ms={"infer": 5.0, "total": 6.0},
                                frame_age_ms=20.0, classes=(2, 1, 0), logits=np.eye(3).tolist(),
                                command=Command(CommandMode.VELOCITY, 0.2, 0.0, -0.3, 0.6),
                                reasons=["frame_stale"] if step == 1 else [],
                                details=["frame_stale: left"] if step == 1 else [], over_budget=False)
            recorder.step(record, frames(10 * step), 1.0 + step, pose=(0.1 * step, 0.0, 0.2))
    episode = read_episode(path)
    assert episode.topics >= {f"/cam/{v}" for v in VIEWS} | {f"/goal/{v}" for v in VIEWS} | {
        "/decision", "/cmd_vel", "/latency", "/safety", "/pose"}
    assert len(episode.steps) == 3 and episode.classes == [(2, 1, 0)] * 3
    assert abs(int(episode.steps[2]["front"].mean()) - 20) <= 2  # JPEG of the step's own frame
    assert np.allclose(episode.poses[2], (0.2, 0.0, 0.2))
    assert episode.metadata["world"] == "MAP 1"
    safety = [data for topic, data, _ in iter_messages(path) if topic == "/safety"]
    assert len(safety) == 1


@pytest.mark.slow  # a whole lm-run --mock process
def test_lm_run_record_writes_a_readable_mcap(tiny_bundle, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "run.mcap"
    result = subprocess.run([sys.executable, "-m", "runtime.cli", "--mock", "--model", str(tiny_bundle), "--steps", "6",
                             "--record", str(out), "--set", f"zenoh.robot=test/{tmp_path.name}", "-q"],
                            cwd=root, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    episode = read_episode(out)
    assert len(episode.steps) == 6 and set(episode.goal) == set(VIEWS)
    assert {"/cmd_vel", "/latency", "/decision"} <= episode.topics
    assert all(c is not None for c in episode.classes)


def test_a_grounded_step_records_its_boxes_and_lossless_masks(tmp_path):
    import json

    import cv2
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    from runtime.grounded.policy import Grounding
    from runtime.grounded.features import Detection, ObjectFeatures

    mask = np.zeros((40, 60), bool)
    mask[10:20, 5:30] = True
    chosen = Detection((5.0, 10.0, 30.0, 20.0), 0.8, "front")
    grounding = Grounding(boxes={"front": chosen, "left": None}, masks={"front": mask, "left": None},
                          features=ObjectFeatures(np.zeros((1, 256, 4, 4), np.float32), (0.1, 0.2, 0.3, 0.4), True),
                          detections={"front": [chosen, Detection((0, 0, 5, 5), 0.5)], "left": []})
    path = tmp_path / "g.mcap"
    with EpisodeRecorder(path) as recorder:
        recorder.grounding(grounding, 1.0)
    messages = {topic: data for topic, data, _ in iter_messages(path)}
    assert set(messages) == {"/grounding", "/mask/front"}
    record = json.loads(messages["/grounding"])
    assert record["found"] and record["chosen"]["left"] is None and len(record["detections"]["front"]) == 2
    image = CompressedImage.FromString(messages["/mask/front"])
    assert image.format == "png"
    decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(decoded > 0, mask)  # lossless: the mask comes back exactly
