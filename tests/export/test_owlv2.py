"""OWLv2: the two towers equal the model, the tokenizer travels, and detection runs without torch."""

import json

import numpy as np
import pytest
import torch

from export.cli import main as export_main
from export.owlv2 import export_owlv2
from export.settings import ExportConfig
from policy.owlv2 import Owlv2ImageGraph, Owlv2TextGraph, load_owlv2
from runtime.grounded.owlv2 import TOKENIZER_FILE, Owlv2Detector, letterbox, load_json_tokenizer, select_patches, tokenize_query
from configs.errors import UserError


@pytest.fixture(scope="module")
def model(tiny_owlv2_dir):
    return load_owlv2(tiny_owlv2_dir)


@pytest.fixture(scope="module")
def exported(model, tiny_owlv2_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("owl_export")
    paths, pad_id, parity = export_owlv2(model, tiny_owlv2_dir, out, ExportConfig().opset)
    return out, paths, pad_id, parity


def test_the_text_and_image_towers_together_compute_the_models_own_forward(model, tiny_owlv2_dir):
    from transformers import AutoTokenizer

    reference = AutoTokenizer.from_pretrained(str(tiny_owlv2_dir))
    batch = reference(["green chair"], padding="max_length", max_length=16, return_tensors="pt")
    views = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        query = Owlv2TextGraph(model)(batch["input_ids"], batch["attention_mask"])
        logits, boxes = Owlv2ImageGraph(model)(views, query[None].expand(2, -1, -1))
        pixels = (views.permute(0, 3, 1, 2).float() / 255 - Owlv2ImageGraph(model).mean) / Owlv2ImageGraph(model).std
        full = model(input_ids=batch["input_ids"].repeat(2, 1), attention_mask=batch["attention_mask"].repeat(2, 1),
                     pixel_values=pixels)
    assert torch.allclose(logits, full.logits, atol=1e-5) and torch.allclose(boxes, full.pred_boxes, atol=1e-6)


def test_the_robot_tokenizes_prompts_as_transformers_does(exported, tiny_owlv2_dir):
    from transformers import AutoTokenizer

    out, _, pad_id, parity = exported
    reference = AutoTokenizer.from_pretrained(str(tiny_owlv2_dir))
    tokenizer = load_json_tokenizer(out / TOKENIZER_FILE)
    for prompt in ("Green Chair", "a photo of a red table", "bluish chair"):
        ids, mask = tokenize_query(tokenizer, prompt, 16, pad_id)
        expected = reference(prompt, padding="max_length", max_length=16)
        assert ids[0].tolist() == expected["input_ids"] and mask[0].tolist() == expected["attention_mask"]
    assert parity.tokenizer_agrees and pad_id == 0
    with pytest.raises(UserError, match="shorten it"):
        tokenize_query(tokenizer, "a green chair and a blue table and a red chair", 8, pad_id)


def test_both_towers_match_pytorch(exported):
    _, paths, _, parity = exported
    assert set(paths) == {"detector_text", "detector_image"} and parity.passed
    assert max(parity.max_abs_text_diff, parity.max_abs_box_diff) < 1e-4


def test_letterboxed_boxes_map_back_to_the_views_pixels():
    view = np.zeros((120, 160, 3), np.uint8)
    square = letterbox(view, 64)
    assert square.shape == (64, 64, 3) and (square[48:] == 128).all() and (square[:48] == 0).all()
    # one patch, box centred in the square's upper-left quarter: (0.25, 0.25, 0.5 wide, 0.5 high)
    found = select_patches(np.array([[3.0]]), np.array([[0.25, 0.25, 0.5, 0.5]]), "front", (120, 160), 0.5)
    assert found[0].box == (0.0, 0.0, 80.0, 80.0) and found[0].score > 0.9
    assert select_patches(np.array([[-3.0]]), np.array([[0.25, 0.25, 0.5, 0.5]]), "front", (120, 160), 0.5) == []


def test_the_onnx_detector_finds_pytorchs_boxes(exported, model):
    import onnxruntime as ort

    out, paths, pad_id, _ = exported
    sessions = [ort.InferenceSession(str(paths[r]), providers=["CPUExecutionProvider"]) for r in ("detector_text", "detector_image")]
    detector = Owlv2Detector(*sessions, load_json_tokenizer(out / TOKENIZER_FILE), 16, pad_id, threshold=0.0)
    detector.set_prompt("green chair")
    view = np.random.default_rng(3).integers(0, 256, size=(96, 96, 3), dtype=np.uint8)
    (found,) = detector.detect([view], ["front"])
    ids, mask = tokenize_query(load_json_tokenizer(out / TOKENIZER_FILE), "green chair", 16, pad_id)
    with torch.no_grad():
        query = Owlv2TextGraph(model)(torch.from_numpy(ids), torch.from_numpy(mask))
        logits, boxes = Owlv2ImageGraph(model)(torch.from_numpy(letterbox(view, 64))[None], query[None])
    expected = select_patches(logits[0].numpy(), boxes[0].numpy(), "front", (96, 96), 0.0)
    assert len(found) == len(expected) == 16
    # random weights give degenerate boxes at the border, so compare corners rather than IoU
    assert max(np.abs(np.subtract(a.box, b.box)).max() for a, b in zip(found, expected)) < 1e-2
    assert max(abs(a.score - b.score) for a, b in zip(found, expected)) < 1e-4


def test_a_detector_directory_of_the_other_kind_is_refused(tiny_gsam2_bundle, tiny_owlv2_dir, tmp_path, capsys):
    root = tiny_gsam2_bundle.parent
    code = export_main([str(root / "head.pt"), "-o", str(tmp_path / "b"), "--detector-dir", str(tiny_owlv2_dir), "-q"])
    assert code != 0 and "--detector" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_the_owlv2_bundle_records_its_towers_and_tokenizer(tiny_owlv2_bundle):
    manifest = json.loads((tiny_owlv2_bundle / "manifest.json").read_text())
    assert {"detector_text", "detector_image", "sam2_encoder", "sam2_decoder", "head"} == set(manifest["graphs"])
    grounding = manifest["grounding"]
    assert grounding["detector"] == "owlv2" and grounding["detector_size"] == [64, 64] and grounding["text_length"] == 16
    assert (tiny_owlv2_bundle / grounding["tokenizer"]).is_file() and manifest["policy_config"]["detector"] == "owlv2"
