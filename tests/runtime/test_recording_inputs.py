"""Episode recordings are read through their schema (runtime/recording.py ``read_episode``): a file
that is not an MCAP episode, or holds a message that does not decode, is one line naming the file,
from lm-train as from the reader."""

import json
import os

import numpy as np
import pytest

from configs.errors import UserError
from drivers.base import Command, CommandMode, Frame, FrameSet
from runtime.loop import StepRecord
from runtime.recording import EpisodeRecorder, decision_classes, read_episode

VIEWS = ("front", "left", "right", "back")


def record(path, classes=(2, 1, 0)):
    with EpisodeRecorder(path) as recorder:
        recorder.views("goal", {v: np.zeros((32, 48, 3), np.uint8) for v in VIEWS}, 0.0)
        step = StepRecord(index=0, stamp_s=1.0, timings_ms={"total": 6.0}, frame_age_ms=20.0, classes=classes,
                          logits=np.eye(3).tolist(), command=Command(CommandMode.VELOCITY, 0.2, 0.0, 0.0, 0.6),
                          reasons=[], details=[], over_budget=False)
        frames = FrameSet(frames={v: Frame(np.full((32, 48, 3), 50, np.uint8), 1.0) for v in VIEWS})
        recorder.step(step, frames, 1.0, pose=(0.1, 0.0, 0.2))
    return path


@pytest.mark.parametrize("make, message", [
    (lambda p: p.write_text("not an mcap at all"), "is not a readable episode recording"),
    (lambda p: p.write_bytes(record(p.with_name("whole.mcap")).read_bytes()[:300]), "is not a readable episode recording"),
    (lambda p: os.mkfifo(p), "is not a regular file"),
    (lambda p: record(p, classes=(5, 1, 0)), "classes [5, 1, 0], not three of 0, 1, 2"),
], ids=["text", "truncated", "fifo", "bad-classes"])
def test_a_recording_that_is_not_an_episode_is_refused_naming_the_file(tmp_path, make, message):
    path = tmp_path / "episode.mcap"
    make(path)
    with pytest.raises(UserError, match=message.replace("[", r"\[").replace("]", r"\]")):
        read_episode(path)


def test_a_decision_is_three_classes_or_none():
    assert decision_classes(json.dumps({"classes": [0, 1, 2]}).encode()) == (0, 1, 2)
    assert decision_classes(json.dumps({"classes": None}).encode()) is None
    for bad in ([0, 1], [0, 1, 3], [True, 1, 1], "012", [[0], 1, 2]):
        with pytest.raises(ValueError):
            decision_classes(json.dumps({"classes": bad}).encode())
    with pytest.raises(ValueError):
        decision_classes(b"[" * 100 + b"]" * 100)


def test_lm_train_names_the_bad_recording_in_one_line(tmp_path, capsys):
    from training.cli import main

    data = tmp_path / "data"
    data.mkdir()
    (data / "episode_0000.mcap").write_text("garbage")
    assert main([str(data), "-o", str(tmp_path / "out.pt"), "--epochs", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "episode_0000.mcap is not a readable episode recording" in err
    assert not (tmp_path / "out.pt").exists()


def test_lm_train_refuses_an_output_it_cannot_write_before_reading_any_episode(tmp_path, capsys):
    from training.cli import main

    data = tmp_path / "data"
    data.mkdir()
    (data / "episode_0000.mcap").write_text("never read: the output is refused first")
    (tmp_path / "a_file").write_text("")
    for output, message in ((tmp_path, "is a directory: name a file"), (tmp_path / "a_file" / "out.pt", "is a file")):
        assert main([str(data), "-o", str(output)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err and "episode" not in err

