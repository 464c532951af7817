"""Learned rounding of a static-int8 encoder's weights: each weight goes up or down, never further,
the graph onnxruntime runs comes nearer fp32, and a convolution that gains nothing keeps nearest."""

import dataclasses
import json

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper

from export.calibration import load_frames
from export.graphs import export_encoder
from export.qdq_mirror import mirror_of, weight_scales
from export.quantize import quantize_static_encoder
from export.rounding import round_int8_encoder
from export.sessions import check_session
from export.settings import QuantizationConfig
from tests.conftest import tiny_policy
from tests.export.test_export_cli import run_cli
from tests.export.test_precision import NO_GATES

VIEWS = ("front", "left", "right", "back")
SETTINGS = QuantizationConfig(weight_rounding="learned", rounding_images=16, rounding_iterations=60, rounding_batch=4)


@pytest.fixture(scope="module")
def quantized(tmp_path_factory, images_dir):
    """A tiny ResNet18's fp32 encoder, its static-int8 graph calibrated on half the frames, and the frames."""
    out = tmp_path_factory.mktemp("rounding")
    fp32 = export_encoder(tiny_policy("resnet18", seed=3), out / "encoder.onnx", 18)
    calibration, holdout = load_frames(images_dir, VIEWS, (64, 64), 12).split(0.5)
    quantize_static_encoder(fp32, out / "encoder.int8.onnx", calibration, "minmax", 8)
    return fp32, out / "encoder.int8.onnx", calibration, holdout


def int8_weights(path):
    model = onnx.load(str(path))
    arrays = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    producer = {out: n for n in model.graph.node for out in n.output}
    return {n.name: arrays[producer[n.input[1]].input[0]] for n in model.graph.node if n.op_type == "Conv"}


def token_error(fp32, int8, images):
    """The int8 graph's tokens' error against fp32's, relative, as lm-export's checks open both."""
    reference, low = check_session(fp32), check_session(int8, int8=True)
    want = np.concatenate([reference.run(None, {"views": images[i:i + 4]})[0] for i in range(0, len(images), 4)])
    got = np.concatenate([low.run(None, {"views": images[i:i + 4]})[0] for i in range(0, len(images), 4)])
    return np.linalg.norm(got - want) / np.linalg.norm(want)


@pytest.fixture(scope="module")
def learned(quantized, tmp_path_factory):
    """The int8 encoder with its rounding learned (``round_int8_encoder``, as lm-export runs it) and the result.
    Learning takes half a minute here; the two tests below read this one run."""
    fp32, int8, calibration, _ = quantized
    path = tmp_path_factory.mktemp("learned") / "learned.onnx"
    path.write_bytes(int8.read_bytes())
    return path, round_int8_encoder(path, fp32, calibration.images(), SETTINGS, lambda line: None)


def test_each_weight_rounds_down_or_up_and_never_further(quantized, learned):
    fp32, int8, _, _ = quantized
    path, result = learned
    mirror = mirror_of(int8, fp32)
    rounded = int8_weights(path)  # the integers as written into the graph onnxruntime runs
    assert set(rounded) == set(mirror.weights) and result.convolutions == len(rounded)
    for name, integers in rounded.items():
        weight = mirror.weights[name].detach()
        grid = weight / weight_scales(weight).view(-1, *[1] * (weight.dim() - 1))
        integers = torch.from_numpy(integers.astype(np.float32))
        assert torch.all((integers == torch.floor(grid).clamp(-128, 127)) | (integers == torch.ceil(grid).clamp(-128, 127)))
    assert result.learned >= 1 and 0 < result.flipped < 0.5
    assert result.output_error_after < result.output_error_before


def test_the_learned_rounding_brings_onnxruntimes_int8_tokens_nearer_fp32(quantized, learned):
    fp32, int8, calibration, holdout = quantized
    path, result = learned
    assert "rounding learned on 16 calibration images" in result.summary()
    for frames in (calibration, holdout):  # the images it learned on, and others
        images = frames.images()
        assert token_error(fp32, path, images) < token_error(fp32, int8, images)
    # only the int8 weights changed: scales, biases and activation ranges are the calibrated ones
    before = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(int8)).graph.initializer}
    after = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}
    weights = {w.tobytes() for w in int8_weights(int8).values()}
    changed = {name for name in before if not np.array_equal(before[name], after[name])}
    assert changed and all(before[name].dtype == np.int8 and before[name].tobytes() in weights for name in changed)


def test_a_convolution_that_gains_nothing_keeps_the_nearest_rounding(quantized, tmp_path):
    fp32, int8, calibration, _ = quantized
    # at a negligible learning rate every soft choice stays at its weight's fraction, which rounds
    # like nearest: no convolution does better, so each keeps onnxruntime's own integers
    still = tmp_path / "still.onnx"
    still.write_bytes(int8.read_bytes())
    settings = dataclasses.replace(SETTINGS, rounding_lr=1e-12, rounding_iterations=2)
    result = round_int8_encoder(still, fp32, calibration.images(), settings, lambda line: None)
    assert result.learned == 0 and result.flipped == 0
    assert result.output_error_after == result.output_error_before
    for name, integers in int8_weights(int8).items():
        assert np.array_equal(integers, int8_weights(still)[name]), name


def test_rounding_settings_are_checked():
    with pytest.raises(ValueError, match="weight_rounding must be one of nearest, learned, not 'stochastic'"):
        QuantizationConfig(weight_rounding="stochastic")
    with pytest.raises(ValueError, match=r"rounding_lr must be in \(0, 1\), not 0"):
        QuantizationConfig(rounding_lr=0)
    with pytest.raises(ValueError, match="rounding_images"):
        QuantizationConfig(rounding_images=0)


def test_lm_export_learns_the_rounding_with_and_without_the_fine_tuning(capsys, resnet_checkpoint, images_dir, tmp_path):
    """The recipe's order in lm-export (what the rounding does is checked above): a few iterations
    and one epoch of fine-tuning are enough to be recorded."""
    common = ("--precision", "int8", "--calibration", images_dir, "-q", "--set", "quantization.weight_rounding=learned",
              "--set", "quantization.rounding_iterations=8", "--set", "quantization.min_action_agreement=0.01",
              "--set", "quantization.finetune_epochs=1", *NO_GATES)
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "alone", *common,
                           "--set", "quantization.finetune_epochs=0")
    assert code == 0, err
    report = json.loads((tmp_path / "alone" / "manifest.json").read_text())["quantization"]
    assert report["encoder_method"].endswith("(minmax calibration), rounding learned")
    assert report["finetune"].startswith("int8 weights' rounding learned on ")
    # after the fine-tuning, the rounding of the fine-tuned weights is learned
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "tuned", *common)
    assert code == 0, err
    report = json.loads((tmp_path / "tuned" / "manifest.json").read_text())["quantization"]
    assert report["encoder_method"].endswith("weights fine-tuned, rounding learned")
    assert report["finetune"].startswith("int8 weights fine-tuned on ") and "; int8 weights' rounding learned on " in report["finetune"]
