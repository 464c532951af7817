"""Teacher manifests as they may be found on disk: whatever a teacher bundle's manifest.json holds,
``verify_teacher`` gives the teacher's graphs or one line naming the problem, never a traceback."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st

from configs.errors import UserError
from runtime.grounded.teacher import TEACHER_GRAPHS, verify_teacher
from runtime.manifest import TEACHER_FORMAT
from tests.json_mutations import mutated

TENSOR = {"name": "x", "shape": ["batch", 3], "dtype": "float32"}


def digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def a_valid_manifest() -> dict:
    """A teacher manifest whose files (tiny stand-ins for the graphs: only their sha256 is read) exist."""
    graphs = {name: {"file": f"{name}.onnx", "sha256": digest(name.encode()), "inputs": [TENSOR], "outputs": [TENSOR]}
              for name in TEACHER_GRAPHS["grounding-dino"]}
    return {"format": TEACHER_FORMAT, "graphs": graphs,
            "grounding": {"detector": "grounding-dino", "tokenizer": "detector_vocab.txt",
                          "tokenizer_sha256": digest(b"[PAD]\n"), "text_length": 12, "detector_size": [96, 128]}}


def teacher_dir(tmp_path_factory, manifest: dict | str) -> Path:
    out = tmp_path_factory.mktemp("teacher")
    for name in TEACHER_GRAPHS["grounding-dino"]:
        (out / f"{name}.onnx").write_bytes(name.encode())
    (out / "detector_vocab.txt").write_bytes(b"[PAD]\n")
    (out / "manifest.json").write_text(manifest if isinstance(manifest, str) else json.dumps(manifest))
    return out


def test_the_valid_manifest_is_a_teacher(tmp_path_factory):
    assert verify_teacher(teacher_dir(tmp_path_factory, a_valid_manifest())).detector == "grounding-dino"


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(manifest=mutated(a_valid_manifest()))
def test_any_teacher_manifest_is_a_teacher_or_refused_in_one_line(tmp_path_factory, manifest):
    try:
        teacher = verify_teacher(teacher_dir(tmp_path_factory, manifest))
    except UserError as error:
        assert str(error) and "\n" not in str(error)
    else:
        assert set(TEACHER_GRAPHS[teacher.detector]) <= set(teacher.graphs)
        assert teacher.grounding.text_length >= 1


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200))
def test_a_manifest_of_any_text_is_refused_in_one_line(tmp_path_factory, text):
    try:
        verify_teacher(teacher_dir(tmp_path_factory, text))
    except UserError as error:
        assert str(error) and "\n" not in str(error)
