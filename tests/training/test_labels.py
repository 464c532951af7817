"""lm-label's parts on hand-made recordings: sampling, the filter, frame files, resume, the split."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from runtime.recording import EpisodeRecorder, RecordedStep, iter_steps
from training.labels import (TeacherSpec, ViewLabel, FrameLabel, centred_iou, frame_path, label_recordings,
                             label_verdict, labelled_views, read_frame, sample_steps, split_by_recording, write_frame)
from training.settings import LabelConfig

VIEWS = ("front", "left", "back", "right")
ROOT = Path(__file__).resolve().parents[2]


def box_mask(shape=(48, 64), x=20, y=14, w=16, h=18) -> np.ndarray:
    mask = np.zeros(shape, bool)
    mask[y:y + h, x:x + w] = True
    return mask


def scene(step: int, still: bool = False) -> dict[str, np.ndarray]:
    """Four views with a bright square that moves one pixel a step (none when ``still``)."""
    views = {}
    for i, view in enumerate(VIEWS):
        image = np.full((48, 64, 3), 40 + 20 * i, np.uint8)
        x = 10 + (0 if still else step)
        image[14:32, x:x + 16] = 220
        views[view] = image
    return views


def record(path: Path, steps: int, still_from: int | None = None, world: str = "random world 5000000",
           **metadata: str) -> Path:
    with EpisodeRecorder(path, metadata={"world": world, **metadata}) as recorder:
        for step in range(steps):
            still = still_from is not None and step >= still_from
            recorder.views("cam", scene(still_from if still else step), step * 0.2)
            recorder.pose((0.1 * step, 0.0, 0.0), step * 0.2)
            recorder.json("/decision", {"step": step, "logits": None, "classes": [1, 1, 1]}, step * 0.2)
    return path


class SquareTeacher:
    """A hand-made teacher: the bright square of each view, score 0.9; counts its frames."""

    calls: list[int] = []

    def label(self, info, step: RecordedStep) -> dict[str, ViewLabel]:
        SquareTeacher.calls.append(step.index)
        return {v: ViewLabel(image[..., 0] > 200, 0.9) for v, image in step.views.items()}


@pytest.fixture
def square_teacher(monkeypatch):
    SquareTeacher.calls = []
    monkeypatch.setattr(TeacherSpec, "build", lambda self: SquareTeacher())
    monkeypatch.setattr(TeacherSpec, "describe", lambda self: {"kind": "test", "name": "square teacher",
                                                               "prompt": self.prompt})
    import training.labels

    training.labels._TEACHERS.clear()
    return TeacherSpec("grounded", "chair", bundle="a square teacher")


def test_steps_are_read_one_at_a_time_with_their_time_and_pose(tmp_path):
    path = record(tmp_path / "a.mcap", 4)
    steps = list(iter_steps(path))
    assert [s.index for s in steps] == [0, 1, 2, 3]
    assert steps[2].stamp_s == pytest.approx(0.4) and steps[2].pose == pytest.approx((0.2, 0.0, 0.0))
    assert set(steps[0].views) == set(VIEWS)


def test_sampling_takes_every_nth_step_and_drops_a_robot_holding_still(tmp_path):
    path = record(tmp_path / "a.mcap", 30, still_from=12)
    moving = [s.index for s in sample_steps(iter_steps(path), stride=3, min_change=0.5)]
    assert moving == [0, 3, 6, 9, 12]  # from step 12 on the views do not change
    every = [s.index for s in sample_steps(iter_steps(path), stride=3, min_change=0.0)]
    assert every == list(range(0, 30, 3))


def test_the_filter_keeps_a_moved_chair_and_a_confident_empty_view():
    config = LabelConfig()
    before = ViewLabel(box_mask(x=10), 0.9)
    assert label_verdict(ViewLabel(box_mask(x=18), 0.9), before, config) is None  # moved, same shape
    assert label_verdict(ViewLabel(np.zeros((48, 64), bool), 0.0), None, config) is None  # a negative
    assert label_verdict(ViewLabel(box_mask(x=0, w=6), 0.9), ViewLabel(np.zeros((48, 64), bool), 0.0), config) is None


def test_the_filter_refuses_a_low_score_a_changed_shape_and_a_mask_that_vanishes_mid_view():
    config = LabelConfig(min_score=0.35, min_neighbour_iou=0.3)
    before = ViewLabel(box_mask(), 0.9)
    assert label_verdict(ViewLabel(box_mask(), 0.2), before, config) == "low score"
    assert label_verdict(ViewLabel(box_mask(w=60, x=2, h=4), 0.9), before, config) == "jump"
    assert label_verdict(ViewLabel(np.zeros((48, 64), bool), 0.0), before, config) == "jump"


def test_centred_iou_compares_shapes_not_places():
    assert centred_iou(box_mask(x=5), box_mask(x=40)) == pytest.approx(1.0)
    assert centred_iou(box_mask(w=16), box_mask(w=8)) == pytest.approx(0.5, abs=0.07)


def test_a_frame_file_round_trips_and_leaves_no_partial_file(tmp_path):
    views = scene(0)
    labels = {v: ViewLabel(views[v][..., 0] > 200, 0.8) for v in views}
    path = tmp_path / "frames" / "k" / "000000.npz"
    write_frame(path, FrameLabel("rec.mcap", "k", 0, 0.0, views, labels), "square teacher")
    back = read_frame(path)
    assert back.recording == "rec.mcap" and back.index == 0
    assert all(np.array_equal(back.views[v], views[v]) and np.array_equal(back.labels[v].mask, labels[v].mask)
               for v in views)
    assert back.labels["front"].score == pytest.approx(0.8)
    assert [p.name for p in path.parent.iterdir()] == ["000000.npz"]


def test_a_broken_frame_file_is_refused_naming_it(tmp_path):
    from configs.errors import UserError

    path = tmp_path / "000000.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(UserError, match="000000.npz is not a readable label file"):
        read_frame(path)


def test_an_interrupted_run_resumes_where_it_stopped_and_ends_as_an_uninterrupted_one(tmp_path, square_teacher, monkeypatch):
    files = [record(tmp_path / "a.mcap", 20), record(tmp_path / "b.mcap", 20)]
    config = LabelConfig(stride=2, min_change=0.0)
    whole = label_recordings(files, square_teacher, tmp_path / "whole", config)
    assert whole.labelled == 20 and whole.index["counts"]["frames"] == 20

    original = SquareTeacher.label

    def stop_after_seven(self, info, step):
        if len(SquareTeacher.calls) == 7:
            raise KeyboardInterrupt
        return original(self, info, step)

    monkeypatch.setattr(SquareTeacher, "label", stop_after_seven)
    SquareTeacher.calls = []
    with pytest.raises(KeyboardInterrupt):
        label_recordings(files, square_teacher, tmp_path / "resumed", config)
    monkeypatch.setattr(SquareTeacher, "label", original)
    SquareTeacher.calls = []
    again = label_recordings(files, square_teacher, tmp_path / "resumed", config)
    assert (again.labelled, again.resumed) == (13, 7) and len(SquareTeacher.calls) == 13
    strip = lambda index: [{k: f[k] for k in ("file", "index", "kept")} for f in index["frames"]]  # noqa: E731
    assert strip(again.index) == strip(whole.index) and again.index["counts"] == whole.index["counts"]
    for entry in whole.index["frames"]:
        a, b = read_frame(tmp_path / "whole" / entry["file"]), read_frame(tmp_path / "resumed" / entry["file"])
        assert all(np.array_equal(a.labels[v].mask, b.labels[v].mask) for v in a.labels)


def test_labels_read_back_at_the_segmenters_size_with_their_recordings(tmp_path, square_teacher):
    files = [record(tmp_path / "a.mcap", 10), record(tmp_path / "b.mcap", 10)]
    run = label_recordings(files, square_teacher, tmp_path / "out", LabelConfig(stride=5, min_change=0.0))
    images, masks, keys, index = labelled_views(tmp_path / "out", (32, 32))
    assert images.shape == (16, 32, 32, 3) and masks.shape == (16, 32, 32) and masks.any((1, 2)).all()
    assert len(set(keys)) == 2 and index["counts"]["kept"] == 16 == run.index["counts"]["kept"]
    assert frame_path(tmp_path / "out", keys[0], 5).is_file()


def test_the_held_out_split_never_puts_one_recording_on_both_sides():
    keys = [f"rec{i % 7}" for i in range(70)]
    held = split_by_recording(keys, 0.3, seed=0)
    assert 0 < held.sum() < len(keys)
    for name in set(keys):
        sides = {bool(h) for k, h in zip(keys, held) if k == name}
        assert len(sides) == 1
    assert held.sum() == 20  # two of the seven recordings


def test_the_split_needs_two_recordings():
    from configs.errors import UserError

    with pytest.raises(UserError, match="at least two recordings"):
        split_by_recording(["only"] * 9, 0.2, seed=0)


def lm_label(capsys, *args: str) -> tuple[int, str]:
    """lm-label in this process: its exit code and what it wrote on stderr."""
    from training.label_cli import main

    capsys.readouterr()
    code = main(list(args))
    return code, capsys.readouterr().err


@pytest.mark.parametrize("problem, make, expected", [
    ("no recording", lambda d: [str(d / "missing.mcap")], "does not exist"),
    ("an empty directory", lambda d: [str((d / "empty").mkdir() or d / "empty")], "holds no .mcap recordings"),
    ("no camera streams", lambda d: [str(no_cameras(d / "x.mcap"))], "has no camera streams"),
    ("an evaluation world", lambda d: [str(record(d / "m.mcap", 2, world="MAP 3"))], "an evaluation world"),
    ("a held-out sweep world", lambda d: [str(record(d / "h.mcap", 2, world="random world 4000007"))],
     "one of lm-eval's held-out sweep worlds"),
    ("a seed that is not digits int() reads", lambda d: [str(record(d / "s.mcap", 2, world="random world ²"))],
     "not 'random world <seed>'"),
    ("no world for the stand-in", lambda d: [str(record(d / "n.mcap", 2, world=""))], "names no world"),
    ("a rig the stand-in cannot render", lambda d: [str(record(d / "r.mcap", 2, rig="stereo"))],
     "recorded with the rig 'stereo'"),
    ("Spot's cameras not said", lambda d: [str(record(d / "c.mcap", 2, rig="spot", spot_cameras="240 by 320"))],
     "which the stand-in teacher cannot render"),
])
def test_bad_recordings_are_refused_in_one_line(tmp_path, capsys, problem, make, expected):
    code, err = lm_label(capsys, *make(tmp_path), "--teacher", "stand-in", "--prompt", "chair", "-o", str(tmp_path / "out"))
    assert code == 2 and expected in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()


def no_cameras(path: Path) -> Path:
    with EpisodeRecorder(path, metadata={"world": "random world 5000000"}) as recorder:
        recorder.json("/decision", {"step": 0, "logits": None, "classes": None}, 0.0)
    return path


@pytest.mark.parametrize("teacher, out, expected", [
    (str(ROOT / "runtime" / "bundled" / "object-centric"), "out", "is a geometry bundle, not a teacher"),
    ("stand-in", "file", "is a file: name a directory"),
    ("nowhere", "out", "neither a teacher bundle directory nor stand-in"),
])
def test_a_bundle_that_is_not_a_teacher_and_an_unwritable_output_are_refused(tmp_path, capsys, teacher, out, expected):
    (tmp_path / "file").write_text("")
    code, err = lm_label(capsys, str(record(tmp_path / "a.mcap", 2)), "--teacher", teacher, "--prompt", "chair",
                         "-o", str(tmp_path / out))
    assert code == 2 and expected in err and len(err.strip().splitlines()) == 1, err


def test_a_directory_labelled_by_another_teacher_is_not_mixed(tmp_path, square_teacher):
    from configs.errors import UserError

    files = [record(tmp_path / "a.mcap", 4)]
    label_recordings(files, square_teacher, tmp_path / "out", LabelConfig())
    index = json.loads((tmp_path / "out" / "labels.json").read_text())
    assert index["teacher"]["name"] == "square teacher"
    with pytest.raises(UserError, match="pick another -o"):
        label_recordings(files, TeacherSpec("stand-in", "table"), tmp_path / "out", LabelConfig())
    (tmp_path / "out" / "labels.json").unlink()  # as a run stopped before its index leaves it
    with pytest.raises(UserError, match="holds labels by square teacher for 'chair'"):
        label_recordings(files, TeacherSpec("stand-in", "table"), tmp_path / "out", LabelConfig())


def test_greyscale_views_are_labelled_and_read_back_as_three_channels(tmp_path, square_teacher, monkeypatch):
    files = []
    for name in ("a", "b"):
        with EpisodeRecorder(tmp_path / f"{name}.mcap") as recorder:
            for step in range(3):
                views = {v: cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for v, image in scene(step).items()}
                recorder.views("cam", views, step * 0.2)
                recorder.json("/decision", {"step": step, "logits": None, "classes": None}, step * 0.2)
        files.append(tmp_path / f"{name}.mcap")
    monkeypatch.setattr(SquareTeacher, "label", lambda self, info, step: {v: ViewLabel(i > 200, 0.9)
                                                                          for v, i in step.views.items()})
    label_recordings(files, square_teacher, tmp_path / "out", LabelConfig(stride=1, min_change=0.0))
    images, masks, _, _ = labelled_views(tmp_path / "out", (24, 32))
    assert images.shape == (24, 24, 32, 3) and (images[..., 0] == images[..., 2]).all() and masks.any()


@pytest.mark.parametrize("change, expected", [
    (lambda index: index.pop("teacher"), "teacher is not named"),
    (lambda index: index["frames"][0].update(file="../../etc/passwd"), "not a path under frames/"),
    (lambda index: index["frames"][0].update(kept="front"), "kept views are not a list"),
    (lambda index: index.update(frames={}), "frames are not a list"),
])
def test_a_tampered_labels_index_is_refused_in_one_line(tmp_path, square_teacher, change, expected):
    from configs.errors import UserError
    from training.labels import read_labels_index

    label_recordings([record(tmp_path / "a.mcap", 4)], square_teacher, tmp_path / "out", LabelConfig())
    index = json.loads((tmp_path / "out" / "labels.json").read_text())
    change(index)
    (tmp_path / "out" / "labels.json").write_text(json.dumps(index))
    with pytest.raises(UserError, match=expected) as error:
        read_labels_index(tmp_path / "out")
    assert "\n" not in str(error.value)


def test_a_frame_file_whose_mask_does_not_fit_its_view_is_refused(tmp_path):
    from configs.errors import UserError

    views = scene(0)
    labels = {v: ViewLabel(np.zeros((8, 8), bool), 0.5) for v in views}
    path = tmp_path / "000000.npz"
    write_frame(path, FrameLabel("r", "k", 0, 0.0, views, labels), "t")
    with pytest.raises(UserError, match="mask of its size"):
        read_frame(path)


def test_frames_are_handed_to_the_pool_as_they_are_read_not_all_held_at_once():
    from training.labels import POOL_BATCH_PER_WORKER, run_tasks

    made = []

    def frames():
        for i in range(30):
            made.append(i)
            yield -i

    done = 0
    for result in run_tasks(abs, frames(), workers=2, total=30):
        done += 1
        assert len(made) - done < 2 * POOL_BATCH_PER_WORKER  # read ahead by at most one batch
    assert done == 30 and len(made) == 30


@settings(max_examples=300, deadline=None)
@given(rig=st.one_of(st.just("spot"), st.just("mock"), st.text(max_size=20)),
       cameras=st.one_of(st.from_regex(r"(greyscale|rgb) [0-9]{1,6}x[0-9]{1,6}", fullmatch=True), st.text(max_size=40)))
def test_any_rig_metadata_is_a_rig_the_stand_in_renders_or_refused_in_one_line(rig, cameras):
    from configs.errors import UserError
    from training.labels import spot_cameras

    try:
        spot = spot_cameras({"recording": "r.mcap", "rig": rig, "spot_cameras": cameras})
    except UserError as error:
        assert str(error) and "\n" not in str(error)
    else:
        assert (spot is None) == (rig == "mock")
        assert spot is None or all(16 <= side <= 4096 for side in spot.size)
