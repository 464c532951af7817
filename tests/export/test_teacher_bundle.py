"""``lm-export --teacher``: the detector and SAM2 alone, for lm-label; no policy loader takes it."""

import json

import numpy as np
import pytest

from configs.errors import UserError
from export.cli import main as export_main
from runtime.grounded.teacher import Teacher, verify_teacher
from runtime.settings import GroundingConfig
from tests.conftest import edited_copy

VIEWS = ["front", "left", "right", "back"]
#: Random tiny weights score low: every box counts, so that masks are compared, not empty views.
ANY_BOX = GroundingConfig(box_threshold=0.0, text_threshold=0.0, owlv2_threshold=0.0)


def views(seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8) for _ in VIEWS]


def test_a_teacher_bundle_holds_the_detector_and_sam2_and_no_head(tiny_teacher_bundle):
    manifest = json.loads((tiny_teacher_bundle / "manifest.json").read_text())
    assert manifest["format"] == "lastmeter.teacher/1"
    assert set(manifest["graphs"]) == {"detector", "sam2_encoder", "sam2_decoder"}
    assert manifest["grounding"]["detector"] == "grounding-dino" and manifest["grounding"]["text_length"] == 12
    assert manifest["grounding"]["sam2_parity"]["min_mask_iou"] >= 0.99  # checked against PyTorch on export
    assert manifest["source"]["sam2_dir"].endswith("sam2") and (tiny_teacher_bundle / "weights.bin").is_file()
    assert verify_teacher(tiny_teacher_bundle).kind == "teacher bundle"
    assert verify_teacher(tiny_teacher_bundle.parent / "bundle").kind == "Grounded SAM2 policy bundle"


def test_the_teacher_masks_what_the_policy_bundles_own_detector_and_sam2_mask(tiny_teacher_bundle, tiny_gsam2_bundle):
    alone = Teacher(tiny_teacher_bundle, "chair", ANY_BOX)
    inside = Teacher(tiny_gsam2_bundle, "chair", ANY_BOX)
    for seed in range(2):
        a, b = alone.masks(views(seed), VIEWS), inside.masks(views(seed), VIEWS)
        assert a.keys() == b.keys() == set(VIEWS)
        for view in VIEWS:
            assert np.array_equal(a[view][0], b[view][0]) and a[view][1] == pytest.approx(b[view][1], abs=1e-6)
        assert any(mask.any() for mask, _ in a.values())


def test_an_owlv2_teacher_masks_what_the_owlv2_policy_bundle_masks(tiny_owlv2_bundle, tiny_owlv2_dir, tmp_path):
    root = tiny_owlv2_bundle.parent
    assert export_main(["--teacher", "--detector", "owlv2", "--sam2-dir", str(root / "sam2"), "--detector-dir",
                        str(tiny_owlv2_dir), "-o", str(tmp_path / "teacher"), "-q"]) == 0
    assert set(json.loads((tmp_path / "teacher" / "manifest.json").read_text())["graphs"]) == {
        "detector_text", "detector_image", "sam2_encoder", "sam2_decoder"}
    alone, inside = Teacher(tmp_path / "teacher", "chair", ANY_BOX), Teacher(tiny_owlv2_bundle, "chair", ANY_BOX)
    a, b = alone.masks(views(3), VIEWS), inside.masks(views(3), VIEWS)
    assert all(np.array_equal(a[v][0], b[v][0]) for v in VIEWS) and any(m.any() for m, _ in a.values())


def test_a_detector_directory_of_the_other_kind_is_one_line(capsys, tiny_teacher_bundle, tiny_owlv2_dir, tmp_path):
    root = tiny_teacher_bundle.parent
    code = export_main(["--teacher", "--sam2-dir", str(root / "sam2"), "--detector-dir", str(tiny_owlv2_dir),
                        "-o", str(tmp_path / "t"), "-q"])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("lm-export: error:")]
    assert code == 2 and len(lines) == 1 and "pass the matching --detector" in lines[0], err
    assert not (tmp_path / "t").exists()  # nothing half-written


@pytest.fixture
def damaged(tiny_teacher_bundle, tmp_path):
    """A copy of the teacher bundle that a test changes: ``change(manifest, directory)``."""
    out = tmp_path / "teacher"
    edit = edited_copy(tiny_teacher_bundle, out)
    return lambda change: edit(lambda manifest: change(manifest, out))


@pytest.mark.parametrize("change, fragment", [
    (lambda m, d: m.pop("grounding"), "is incomplete (no grounding)"),
    (lambda m, d: m["grounding"].update(detector="yolo"), "grounding.detector must be one of"),
    (lambda m, d: m["graphs"].pop("sam2_decoder"), "lacks the teacher's sam2_decoder graph"),
    (lambda m, d: m["grounding"].update(tokenizer="../../etc/passwd"), "outside the bundle"),
    (lambda m, d: (d / m["grounding"]["tokenizer"]).write_text("[PAD]\n"), "does not match the manifest"),
    (lambda m, d: (d / "detector.onnx").write_bytes(b"not a graph"), "does not match the manifest"),
], ids=["no-grounding", "unknown-detector", "no-decoder", "tokenizer-outside", "tokenizer-changed", "graph-changed"])
def test_a_damaged_teacher_bundle_is_one_line(damaged, change, fragment):
    with pytest.raises(UserError, match="") as caught:
        verify_teacher(damaged(change))
    assert fragment in str(caught.value) and "\n" not in str(caught.value)


def test_a_policy_bundle_without_grounding_stages_is_not_a_teacher(tiny_bundle):
    with pytest.raises(UserError, match="bundle, not a teacher: a teacher is a Grounded SAM2 bundle"):
        verify_teacher(tiny_bundle)
