"""Grounding DINO: the exportable text masks, the graph against PyTorch, and torch-free detection."""

import numpy as np
import pytest
import torch

from export.detector import export_grounding_dino
from export.settings import ExportConfig
from policy.grounding_dino import GroundingDinoGraph, exportable_text_masks, load_grounding_dino
from runtime.grounded.detector import GroundingDinoDetector, load_tokenizer, select_boxes, tokenize_prompt
from configs.errors import UserError
from tests.conftest import tiny_grounding_dino_config, write_tiny_bert_vocab

PROMPTS = ["green chair", "a chair . a table .", "red chair?", "chair"]


@pytest.fixture(scope="module")
def vocab(tmp_path_factory):
    return write_tiny_bert_vocab(tmp_path_factory.mktemp("vocab") / "vocab.txt")


@pytest.fixture(scope="module")
def detector(tmp_path_factory, vocab):
    torch.manual_seed(0)
    model = load_grounding_dino(config=tiny_grounding_dino_config())
    out = tmp_path_factory.mktemp("det")
    path, parity = export_grounding_dino(model, vocab, out, (96, 128), 12, ExportConfig().opset)
    return model, out, path, parity


def test_prompts_are_tokenized_the_way_grounding_dinos_processor_writes_them(vocab):
    tokenizer = load_tokenizer(vocab)
    ids, mask = tokenize_prompt(tokenizer, "Green Chair", 8)
    assert ids.tolist() == [101, 1040, 1042, 1012, 102, 0, 0, 0] and mask.tolist() == [1, 1, 1, 1, 1, 0, 0, 0]
    with pytest.raises(UserError, match="shorten it"):
        tokenize_prompt(tokenizer, "a green chair . a blue table . a red chair", 8)
    with pytest.raises(UserError, match="prompt is empty"):
        tokenize_prompt(tokenizer, "  ", 8)


def test_the_exportable_text_masks_equal_transformers_helper_on_real_prompts(vocab):
    from transformers.models.grounding_dino.modeling_grounding_dino import (
        generate_masks_with_special_tokens_and_transfer_map as reference,
    )

    tokenizer = load_tokenizer(vocab)
    special = torch.tensor([101, 102, 1012, 1029])
    ids = torch.from_numpy(np.stack([tokenize_prompt(tokenizer, p, 14)[0] for p in PROMPTS]))
    expected_mask, expected_positions = reference(ids, special)
    mask, positions = exportable_text_masks(ids, special)
    assert torch.equal(mask, expected_mask) and torch.equal(positions, expected_positions)


def test_padding_the_prompt_does_not_change_the_scores_of_its_tokens(vocab):
    torch.manual_seed(1)
    graph = GroundingDinoGraph(load_grounding_dino(config=tiny_grounding_dino_config())).eval()
    tokenizer = load_tokenizer(vocab)
    views = torch.randint(0, 256, (1, 96, 128, 3), dtype=torch.uint8)
    outputs = []
    for length in (6, 12):
        ids, mask = (torch.from_numpy(a)[None] for a in tokenize_prompt(tokenizer, "green chair", length))
        with torch.no_grad():
            outputs.append(graph(views, ids, mask))
    (short_logits, short_boxes), (long_logits, long_boxes) = outputs
    assert torch.allclose(short_logits[..., :5], long_logits[..., :5], atol=1e-5)
    assert torch.allclose(short_boxes, long_boxes, atol=1e-5)
    assert torch.isinf(long_logits[..., 5:]).all()  # padded positions are masked


def test_the_detector_graph_matches_pytorch_and_carries_its_vocabulary(detector):
    _, out, path, parity = detector
    assert path.is_file() and (out / "detector_vocab.txt").is_file()
    assert parity.passed and parity.masked_positions_agree and parity.max_abs_box_diff < 1e-4


def test_the_onnx_detector_finds_pytorchs_boxes_in_view_pixels(detector, vocab):
    import cv2
    import onnxruntime as ort

    model, out, path, _ = detector
    det = GroundingDinoDetector(ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]),
                                load_tokenizer(out / "detector_vocab.txt"), 12, box_threshold=0.0, text_threshold=0.0)
    det.set_prompt("green chair")
    rng = np.random.default_rng(2)
    views = [rng.integers(0, 256, size=(120, 200, 3), dtype=np.uint8) for _ in range(2)]  # not the graph's size
    found = det.detect(views, ["front", "left"])
    assert [len(f) for f in found] == [20, 20]  # thresholds 0: every query
    assert all(0 <= d.box[0] <= d.box[2] <= 200 and 0 <= d.box[1] <= d.box[3] <= 120 for d in found[0])
    ids, mask = tokenize_prompt(load_tokenizer(vocab), "green chair", 12)
    batch = torch.from_numpy(np.stack([cv2.resize(v, (128, 96)) for v in views]))
    with torch.no_grad():
        logits, boxes = GroundingDinoGraph(model)(batch, torch.from_numpy(ids)[None].repeat(2, 1),
                                                  torch.from_numpy(mask)[None].repeat(2, 1))
    expected = select_boxes(logits[1].numpy(), boxes[1].numpy(), ids, "left", (120, 200), 0.0, 0.0)
    assert np.allclose([d.box for d in found[1]], [d.box for d in expected], atol=1e-2)


def test_boxes_need_both_the_box_and_the_text_threshold():
    ids = np.array([101, 1040, 1042, 1012, 102, 0])
    logits = np.full((3, 8), -np.inf)
    logits[0, 1:3] = 2.0  # word tokens score 0.88: kept
    logits[1, 0] = 2.0  # only [CLS] scores high: no word passes the text threshold
    logits[2, 1:3] = -1.0  # 0.27: under the box threshold
    boxes = np.array([[0.5, 0.5, 0.2, 0.4]] * 3)
    found = select_boxes(logits, boxes, ids, "front", (100, 200), 0.4, 0.45)
    assert len(found) == 1
    assert found[0].box == pytest.approx((80.0, 30.0, 120.0, 70.0)) and found[0].score == pytest.approx(0.8808, abs=1e-3)


def test_two_queries_swapped_by_a_top_k_tie_still_pass_but_a_wrong_box_does_not():
    from export.detector import compare_detections

    rng = np.random.default_rng(3)
    boxes = rng.random((1, 100, 4)).astype(np.float32)
    logits = rng.normal(size=(1, 100, 8)).astype(np.float32)
    logits[..., 6:] = -np.inf
    swapped_boxes, swapped_logits = boxes.copy(), logits.copy()
    swapped_boxes[0, [10, 11]] = boxes[0, [11, 10]]
    swapped_logits[0, [10, 11]] = logits[0, [11, 10]] + 0.3  # their content follows the slot
    parity = compare_detections(swapped_logits, swapped_boxes, logits, boxes, 1e-3, 0.98)
    assert parity.passed and parity.query_agreement == pytest.approx(0.98)
    wrong = boxes.copy()
    wrong[0, 5] += 0.2
    assert not compare_detections(logits, wrong, logits, boxes, 1e-3, 0.98).passed
