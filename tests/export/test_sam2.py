"""SAM2's graphs: exported, checked against PyTorch, and run by the torch-free runner."""

import numpy as np
import pytest
import torch

from export.sam2 import export_sam2
from export.settings import ExportConfig
from policy.sam2 import Sam2DecoderGraph, Sam2EncoderGraph, load_sam2
from configs.errors import UserError
from runtime.grounded.features import mask_iou, object_features
from runtime.sessions import session_options
from runtime.grounded.sam2 import Sam2Runner
from runtime.settings import InferenceConfig
from tests.conftest import tiny_sam2_config


@pytest.fixture(scope="module")
def sam2(tmp_path_factory):
    torch.manual_seed(0)
    model = load_sam2(config=tiny_sam2_config())
    out = tmp_path_factory.mktemp("sam2")
    paths, parity = export_sam2(model, out, ExportConfig().opset)
    return model, paths, parity


def runner(paths):
    import onnxruntime as ort

    options = session_options(InferenceConfig())
    return Sam2Runner(*(ort.InferenceSession(str(paths[k]), options, providers=["CPUExecutionProvider"])
                        for k in ("sam2_encoder", "sam2_decoder")))


def test_both_graphs_match_pytorch(sam2):
    _, paths, parity = sam2
    assert paths["sam2_encoder"].is_file() and paths["sam2_decoder"].is_file()
    assert parity.passed
    assert parity.max_abs_embedding_diff < 1e-4 and parity.min_mask_iou >= 0.99


def test_the_runner_gives_pytorchs_masks_and_object_features_in_view_pixels(sam2):
    model, paths, _ = sam2
    rng = np.random.default_rng(1)
    views = [rng.integers(0, 256, size=(96, 160, 3), dtype=np.uint8) for _ in range(4)]  # not SAM2's square
    box = (20.0, 10.0, 120.0, 80.0)
    sam = runner(paths)
    frame = sam.embed(views)
    assert frame.embeddings.shape == (4, 256, 8, 8)
    mask, _ = sam.segment(frame, 1, box)
    assert mask.shape == (96, 160)

    import cv2

    square = torch.from_numpy(np.stack([cv2.resize(v, (128, 128)) for v in views]))
    scaled = torch.tensor([[[20 * 128 / 160, 10 * 128 / 96, 120 * 128 / 160, 80 * 128 / 96]]])
    with torch.no_grad():
        features = Sam2EncoderGraph(model)(square)
        logits, _ = Sam2DecoderGraph(model)(*(f[1:2] for f in features), scaled)
    expected = cv2.resize(logits[0].numpy(), (160, 96)) > 0
    assert mask_iou(mask, expected) >= 0.99
    assert np.allclose(frame.embeddings, features[2].numpy(), atol=1e-4)

    tokens, masks = sam.object_features(frame, [None, box, None, None], (4, 4))
    assert masks[0] is None and masks[1] is not None
    reference = object_features(list(features[2].numpy()), [None, expected, None, None], (4, 4))
    assert expected.any() and tokens.found and reference.found
    assert np.allclose(tokens.tokens, reference.tokens, atol=1e-3)


def test_a_directory_without_a_model_is_refused(tmp_path):
    with pytest.raises(UserError, match="not a Hugging Face model directory"):
        load_sam2(tmp_path)


def test_a_saved_sam2_loads_from_its_local_directory(tmp_path):
    torch.manual_seed(2)
    model = load_sam2(config=tiny_sam2_config())
    model.save_pretrained(tmp_path / "sam2-tiny")
    loaded = load_sam2(tmp_path / "sam2-tiny")
    views = torch.randint(0, 256, (1, 128, 128, 3), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.allclose(Sam2EncoderGraph(model)(views)[2], Sam2EncoderGraph(loaded)(views)[2])


def test_lm_export_adds_sam2_to_a_gsam2_head_bundle(tmp_path, capsys):
    import json

    from export.cli import main
    from policy import save_checkpoint
    from runtime.manifest import verify_bundle
    from tests.conftest import tiny_policy

    torch.manual_seed(0)  # the fixture's SAM2: its graphs are exported once (tests/graph_cache.py)
    load_sam2(config=tiny_sam2_config()).save_pretrained(tmp_path / "sam2")
    checkpoint = save_checkpoint(tiny_policy("gsam2-head"), tmp_path / "g.pt")
    assert main([str(checkpoint), "-o", str(tmp_path / "b"), "--sam2-dir", str(tmp_path / "sam2"), "-q"]) == 0
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert set(manifest["graphs"]) == {"head", "sam2_encoder", "sam2_decoder"}
    assert manifest["grounding"]["sam2_input_size"] == 128 and manifest["grounding"]["sam2_parity"]["min_mask_iou"] >= 0.99
    verify_bundle(tmp_path / "b")
    # SAM2 with a ResNet18 policy is a mistake, said in one line
    resnet = save_checkpoint(tiny_policy("resnet18"), tmp_path / "r.pt")
    assert main([str(resnet), "-o", str(tmp_path / "r"), "--sam2-dir", str(tmp_path / "sam2"), "-q"]) == 2
    assert "belong to gsam2-head policies" in capsys.readouterr().err
