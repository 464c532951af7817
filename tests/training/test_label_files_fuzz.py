"""Label files as they may be found on disk (hand-edited, truncated, from another tool): whatever
labels.json or a frame file holds, reading them gives the labels or one line naming the problem,
never a traceback."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from configs.errors import UserError
from tests.json_mutations import mutated
from training.labels import LABELS_FORMAT, FrameLabel, ViewLabel, labelled_views, read_frame, write_frame

VIEWS = ("front", "left")


def a_frame() -> FrameLabel:
    views = {v: np.full((12, 16, 3), 60 + 40 * i, np.uint8) for i, v in enumerate(VIEWS)}
    labels = {v: ViewLabel(np.eye(12, 16, dtype=bool), 0.8) for v in VIEWS}
    return FrameLabel("a.mcap", "a-0123", 5, 1.0, views, labels)


def a_valid_index() -> dict:
    return {"format": LABELS_FORMAT, "teacher": {"name": "square teacher"}, "counts": {"kept": 2},
            "frames": [{"file": "frames/a-0123/000005.npz", "key": "a-0123", "kept": list(VIEWS)}]}


def refused_in_one_line(error: UserError) -> None:
    assert str(error) and "\n" not in str(error)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(index=mutated(a_valid_index()))
def test_any_labels_index_reads_back_or_is_refused_in_one_line(tmp_path_factory, index):
    out = tmp_path_factory.mktemp("labels")
    write_frame(out / "frames" / "a-0123" / "000005.npz", a_frame(), "square teacher")
    (out / "labels.json").write_text(json.dumps(index))
    try:
        images, masks, keys, _ = labelled_views(out, (8, 8))
    except UserError as error:
        refused_in_one_line(error)
    else:
        assert images.shape[1:] == (8, 8, 3) and masks.shape == images.shape[:3] and len(keys) == len(images)


def frame_bytes(meta, arrays: dict[str, np.ndarray]) -> bytes:
    stream = io.BytesIO()
    np.savez(stream, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    return stream.getvalue()


arrays = st.builds(lambda dtype, shape: np.zeros(shape, dtype),
                   st.sampled_from([np.uint8, np.bool_, np.float32, np.int64, np.uint16]),
                   st.lists(st.integers(0, 13), min_size=0, max_size=4).map(tuple))


@st.composite
def frame_files(draw):
    """A frame file's meta and arrays, each one mutation from what lm-label writes, or anything."""
    frame = a_frame()
    meta = {"format": LABELS_FORMAT, "recording": frame.recording, "key": frame.key, "index": frame.index,
            "stamp_s": frame.stamp_s, "teacher": "t", "scores": {v: 0.8 for v in VIEWS}}
    files = {f"image/{v}": frame.views[v] for v in VIEWS} | {f"mask/{v}": frame.labels[v].mask for v in VIEWS}
    if draw(st.booleans()):
        meta = draw(mutated(meta))
    if draw(st.booleans()):
        name = draw(st.sampled_from(sorted(files) + ["image/extra", "mask/extra"]))
        if draw(st.booleans()):
            files[name] = draw(arrays)
        else:
            files.pop(name, None)
    return meta, files


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(file=frame_files())
def test_any_frame_file_reads_back_or_is_refused_in_one_line(tmp_path_factory, file):
    meta, files = file
    path = Path(tmp_path_factory.mktemp("frame")) / "000005.npz"
    path.write_bytes(frame_bytes(meta, files))
    try:
        frame = read_frame(path)
    except UserError as error:
        refused_in_one_line(error)
        assert str(path) in str(error)
    else:
        assert isinstance(frame.key, str) and isinstance(frame.index, int) and isinstance(frame.stamp_s, float)
        for view, image in frame.views.items():
            assert image.dtype == np.uint8 and frame.labels[view].mask.shape == image.shape[:2]
            assert 0.0 <= frame.labels[view].score <= 1.0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300))
def test_a_frame_file_of_any_bytes_is_refused_in_one_line(tmp_path_factory, data):
    path = Path(tmp_path_factory.mktemp("frame")) / "000005.npz"
    path.write_bytes(data)
    try:
        read_frame(path)
    except UserError as error:
        refused_in_one_line(error)
