"""A geometry bundle with its own mask stage: lm-export --segmenter, and the runtime's segmenter source."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from configs.errors import UserError
from export.bundle import export_bundle
from export.segmenter import SEGMENTER_FILE, parity_views
from export.settings import ExportConfig, SegmenterExportConfig
from policy.config import PolicyConfig
from policy.model import build_policy
from policy.segmenter import Segmenter, SegmenterConfig, load_segmenter, save_segmenter
from runtime.geometry import CameraGeometry, GeometrySpec, geometry_features
from runtime.manifest import sha256_file
from runtime.settings import GroundingConfig

SPEC = GeometrySpec(cameras=(CameraGeometry("front", 0.0, 110.0, 7.0, 0.55, 0.45, 0.0),
                             CameraGeometry("back", 180.0, 110.0, 7.0, 0.55, -0.45, 0.0)), columns=4, bearing_bins=12)
SIZE = (48, 48)


def tiny_segmenter(seed: int = 0) -> Segmenter:
    torch.manual_seed(seed)
    model = Segmenter(SegmenterConfig(widths=(4, 8, 8, 8, 8), input_size=SIZE))
    with torch.no_grad():  # a bias that makes about half of the pixels the target's, so masks are non-trivial
        model.classifier.bias.fill_(0.0)
    return model.eval()


def views(seed: int, size=SIZE) -> dict:
    frames = parity_views(len(SPEC.views), size, seed)
    return {v: frames[i] for i, v in enumerate(SPEC.views)}


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    torch.manual_seed(0)
    config = PolicyConfig(encoder="geometry", geometry=SPEC, views=SPEC.views, hidden_dim=32, decoder_layers=3,
                          image_size=SIZE)
    policy = build_policy(config)
    rng = np.random.default_rng(0)
    policy.set_feature_statistics(torch.from_numpy(np.stack(
        [geometry_features({v: rng.random(SIZE) < 0.3 for v in SPEC.views}, SPEC) for _ in range(10)])))
    root = tmp_path_factory.mktemp("segmenter")
    segmenter = tiny_segmenter()
    checkpoint = save_segmenter(segmenter, root / "segmenter.pt", {"held_out_mean_iou": 0.5})
    loaded = load_segmenter(checkpoint)
    fp32_only = ExportConfig(segmenter=SegmenterExportConfig(try_int8=False))
    export_bundle(policy, root / "with", fp32_only, segmenter=loaded, segmenter_source={"sha256": sha256_file(checkpoint)})
    export_bundle(policy, root / "without")
    return segmenter, root / "with", root / "without", policy


def test_the_bundle_carries_the_segmenter_graph_with_its_categories_and_checks(bundles):
    _, bundle, _, _ = bundles
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert set(manifest["graphs"]) == {"head", "segmenter"}
    assert manifest["graphs"]["segmenter"]["sha256"] == sha256_file(bundle / SEGMENTER_FILE)
    stage = manifest["segmenter"]
    assert stage["categories"] == ["chair"] and stage["vocabulary"]["stool"] == "chair"
    assert stage["input"] == {"height": 48, "width": 48, "channels": 3, "dtype": "uint8", "layout": "NHWC", "color": "RGB"}
    assert stage["parity"]["max_abs_logit_diff"] <= 1e-3 and stage["training"]["held_out_mean_iou"] == 0.5
    assert stage["precision"] == "fp32" and stage["int8"] is None  # try_int8 off


def test_an_int8_segmenter_is_kept_only_where_it_passes_both_gates(bundles, tmp_path):
    segmenter, _, _, policy = bundles
    settings = ExportConfig(segmenter=SegmenterExportConfig(try_int8=True, int8_calibration_views=8))
    export_bundle(policy, tmp_path / "b", settings, segmenter=segmenter)
    stage = json.loads((tmp_path / "b" / "manifest.json").read_text())["segmenter"]
    report = stage["int8"]
    faster = report["latency_ms"]["int8"] < report["latency_ms"]["fp32"]
    assert report["kept"] == (report["iou_with_fp32"] >= 0.95 and faster)
    assert stage["precision"] == ("int8" if report["kept"] else "fp32")
    assert report["kept"] or report["refused_because"]
    assert not (tmp_path / "b" / "segmenter.int8.onnx").exists()


def test_onnxruntime_segments_as_torch_does(bundles):
    import onnxruntime as ort

    segmenter, bundle, _, _ = bundles
    session = ort.InferenceSession(str(bundle / SEGMENTER_FILE), providers=["CPUExecutionProvider"])
    frames = parity_views(5, SIZE, seed=42)
    ours = session.run(None, {"views": frames})[0]
    with torch.no_grad():
        reference = segmenter(torch.from_numpy(frames)).numpy()
    assert ours.shape == (5, 1, 48, 48)
    assert np.abs(ours - reference).max() <= 1e-3
    assert ((ours > 0) == (reference > 0)).mean() >= 0.999
    assert 0.05 < (reference > 0).mean() < 0.95  # the masks compared are not all one value


def test_the_runtime_takes_its_masks_from_the_segmenter_by_default(bundles):
    from runtime.geometry_policy import GeometryPolicy

    segmenter, bundle, _, _ = bundles
    policy = GeometryPolicy.load(bundle)  # grounding.source=auto
    assert policy.config.source == "segmenter" and policy.streams == SPEC.views  # no oracle mask streams asked for
    policy.set_goal(views(1), "green chair")
    masks = policy.prepare(views(2))
    with torch.no_grad():
        logits = segmenter(torch.from_numpy(np.stack([views(2)[v] for v in SPEC.views]))).numpy()[:, 0]
    for i, view in enumerate(SPEC.views):
        expected = logits[i] > 0
        assert masks[view] is not None and (masks[view] == expected).mean() >= 0.999
    logits = policy.infer(masks)
    assert logits.shape == (1, 3, 3) and np.isfinite(logits).all()


def test_masks_come_back_at_each_views_own_size(bundles):
    from runtime.geometry_policy import GeometryPolicy

    policy = GeometryPolicy.load(bundles[1])
    policy.set_goal(views(1), "chair")
    masks = policy.prepare(views(3, size=(96, 128)))
    assert all(m is None or m.shape == (96, 128) for m in masks.values())


def _spied(policy, monkeypatch, tracker_out):
    """The policy with its tracker giving ``tracker_out`` to the first update (then what it is given)
    and its segmenter's closer look recorded."""
    updates, looked = [], []
    front = np.zeros(SIZE, bool)
    front[20:30, 20:30] = True

    def update(masks, images=None):
        updates.append(dict(masks))
        return tracker_out if len(updates) == 1 else dict(masks)

    def closer_look(images, order, rows, zoom):
        looked.append((tuple(order), zoom, rows))
        return {v: front if v == "front" else None for v in order}

    monkeypatch.setattr(policy.tracker, "update", update)
    monkeypatch.setattr(policy.segmenter, "closer_look", closer_look)
    return updates, looked, front


@pytest.mark.parametrize("case", ["nothing found", "target found", "ambiguous", "zoom off"])
def test_only_a_step_whose_masks_give_no_target_looks_closer(bundles, monkeypatch, case):
    from runtime.geometry_policy import GeometryPolicy, ViewMasks

    grounding = GroundingConfig(segmenter_zoom=0 if case == "zoom off" else 2)
    policy = GeometryPolicy.load(bundles[1], grounding=grounding)
    policy.set_goal(views(1), "chair")
    seen = {v: None for v in SPEC.views}
    if case == "target found":
        seen["back"] = np.ones(SIZE, bool)
    updates, looked, front = _spied(policy, monkeypatch, seen)
    if case == "ambiguous":
        policy.tracker.ambiguous = "2 objects 40 deg apart look like the target"
    policy.infer(ViewMasks({v: None for v in SPEC.views}, views(2), category=True))
    if case != "nothing found":
        assert not looked and len(updates) == 1
        return
    assert [order for order, _, _ in looked] == [SPEC.views] and looked[0][1] == 2
    assert set(looked[0][2]) == set(SPEC.views)  # each view's horizon row, from its camera
    assert len(updates) == 2 and updates[1]["front"] is front and updates[1]["back"] is None
    assert policy.found  # the closer look's chair reached the features


def test_a_prompt_outside_the_vocabulary_is_refused_in_one_line(bundles):
    from runtime.geometry_policy import GeometryPolicy

    policy = GeometryPolicy.load(bundles[1])
    with pytest.raises(UserError, match="names none of the segmenter's categories") as error:
        policy.set_goal(views(1), "red sofa")
    assert "\n" not in str(error.value)


def test_sources_the_bundle_cannot_serve_are_refused(bundles):
    from runtime.geometry_policy import GeometryPolicy

    _, with_segmenter, without, _ = bundles
    with pytest.raises(UserError, match="use grounding.source=segmenter"):
        GeometryPolicy.load(with_segmenter, grounding=GroundingConfig(source="detector"))
    for source in ("segmenter", "auto"):
        with pytest.raises(UserError, match="--segmenter SEG.pt"):
            GeometryPolicy.load(without, grounding=GroundingConfig(source=source))
    assert GeometryPolicy.load(with_segmenter, grounding=GroundingConfig(source="oracle")).segmenter is None


def test_lm_export_adds_the_segmenter_only_to_geometry_policies(tmp_path):
    from export.cli import main

    save_segmenter(tiny_segmenter(), tmp_path / "seg.pt")
    config = PolicyConfig(encoder="resnet18", image_size=(64, 64))
    from policy.checkpoint import save_checkpoint

    save_checkpoint(build_policy(config), tmp_path / "r18.pt")
    assert main([str(tmp_path / "r18.pt"), "--segmenter", str(tmp_path / "seg.pt"), "-o", str(tmp_path / "b"), "-q"]) == 2
    assert not (tmp_path / "b").exists()


def test_a_file_that_is_not_a_segmenter_is_refused_in_one_line(tmp_path):
    torch.save({"format": "lastmeter.policy/1", "config": {}, "state_dict": {}}, tmp_path / "policy.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    for name, reason in (("policy.pt", "expected 'lastmeter.segmenter/1'"), ("junk.pt", "not a segmenter checkpoint"),
                         ("missing.pt", "does not exist")):
        with pytest.raises(UserError, match=reason) as error:
            load_segmenter(tmp_path / name)
        assert "\n" not in str(error.value)


def test_stepping_the_segmenter_bundle_leaves_torch_unloaded(bundles):
    code = ("import sys\n"
            "from runtime.geometry_policy import GeometryPolicy\n"
            "import numpy as np\n"
            f"p = GeometryPolicy.load({str(bundles[1])!r})\n"
            "frames = np.random.default_rng(1).integers(0, 255, (2, 48, 48, 3), dtype=np.uint8)\n"
            "p.set_goal({'front': frames[0], 'back': frames[1]}, 'chair')\n"
            "p.infer(p.prepare({'front': frames[1], 'back': frames[0]}))\n"
            "sys.exit(1 if 'torch' in sys.modules else 0)\n")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def distilled(tmp_path, figure: float):
    teacher = {"name": "simulator stand-in teacher (exact masks)", "held_out_recordings": 3,
               "held_out_teacher_iou": figure}
    return save_segmenter(tiny_segmenter(), tmp_path / f"student-{figure}.pt", {"teacher": teacher})


def test_lm_export_refuses_a_distilled_segmenter_under_its_teachers_iou_naming_the_figure(tmp_path, capsys):
    from export.cli import main

    head = "tests/data/object-centric-head.pt"
    assert main([head, "--segmenter", str(distilled(tmp_path, 0.712)), "-o", str(tmp_path / "b"), "-q"]) == 2
    error = capsys.readouterr().err.strip()
    assert "0.712" in error and "min_teacher_iou 0.8" in error and len(error.splitlines()) == 1
    assert not (tmp_path / "b").exists()


def test_the_teacher_gate_passes_a_student_that_meets_it_and_one_without_a_teacher():
    from export.cli import check_distilled

    student = tiny_segmenter()
    check_distilled(student, "render-trained.pt", 0.8)  # trained on renders: no teacher to meet
    student.training_info = {"teacher": {"name": "t", "held_out_teacher_iou": 0.85}}
    check_distilled(student, "student.pt", 0.8)
    with pytest.raises(UserError, match="0.850"):
        check_distilled(student, "student.pt", 0.9)
    student.training_info = {"teacher": {"name": "t"}}
    with pytest.raises(UserError, match="not recorded"):
        check_distilled(student, "student.pt", 0.8)
