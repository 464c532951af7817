"""Quantization-aware fine-tuning of a static-int8 encoder: the torch mirror of its QDQ graph, and
the rewritten graph that the exporter's checks then judge."""

import dataclasses

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx import numpy_helper

from export.calibration import load_frames
from export.finetune import finetune_int8_encoder
from export.graphs import export_encoder
from export.qdq_mirror import QDQMirror
from export.quantize import quantize_static_encoder
from export.sessions import check_session
from export.settings import QuantizationConfig
from tests.conftest import tiny_policy

VIEWS = ("front", "left", "right", "back")


@pytest.fixture(scope="module")
def quantized(tmp_path_factory, images_dir):
    """A tiny ResNet18 policy, its fp32 encoder graph, that graph after onnxruntime's pre-processing,
    its static-int8 graph calibrated on half the frames, and the frames (calibration, hold-out)."""
    from onnxruntime.quantization.shape_inference import quant_pre_process

    out = tmp_path_factory.mktemp("finetune")
    policy = tiny_policy("resnet18", seed=3)
    fp32 = export_encoder(policy, out / "encoder.onnx", 18)
    quant_pre_process(str(fp32), str(out / "prepared.onnx"), skip_symbolic_shape=True)
    calibration, holdout = load_frames(images_dir, VIEWS, (64, 64), 12).split(0.5)
    quantize_static_encoder(fp32, out / "encoder.int8.onnx", calibration, "minmax", 8)
    return policy, fp32, out / "prepared.onnx", out / "encoder.int8.onnx", calibration, holdout


def run(path, views):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"views": views})[0]


def initializers(path):
    return {i.name: numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}


def test_the_mirror_runs_the_fp32_graph(quantized):
    _, fp32, prepared, int8, calibration, _ = quantized
    with torch.no_grad():
        as_fp32 = QDQMirror(int8, prepared)(torch.from_numpy(calibration.views[0]), quantize=False).numpy()
    expected32 = run(fp32, calibration.views[0])
    np.testing.assert_allclose(as_fp32, expected32, atol=1e-4 * np.abs(expected32).max())


def test_the_mirror_rounds_like_the_int8_graph(quantized):
    _, fp32, prepared, int8, calibration, _ = quantized
    views = calibration.views[0]
    with torch.no_grad():
        as_int8 = QDQMirror(int8, prepared)(torch.from_numpy(views)).numpy()
    # opened as lm-export's checks open it: on a CPU without VNNI or AMX the convolution on the image
    # runs exact (inference.int8_saturation_guard), where onnxruntime's uint8 x int8 sums would saturate
    expected32 = run(fp32, views)
    expected8 = check_session(int8, int8=True).run(None, {"views": views})[0]
    # a value on a rounding boundary may go either way (accumulation order differs) and carry on
    # through later layers, but most int8 tokens are onnxruntime's to the bit, and the mirror's
    # are nearer onnxruntime's int8 tokens than the fp32 ones are
    assert np.mean(as_int8 == expected8) > 0.5
    assert np.abs(as_int8 - expected8).mean() < np.abs(expected32 - expected8).mean()


def test_saving_the_weights_unchanged_writes_the_same_int8_graph(quantized, tmp_path):
    _, _, prepared, int8, _, _ = quantized
    QDQMirror(int8, prepared).save(tmp_path / "again.onnx")
    before, after = initializers(int8), initializers(tmp_path / "again.onnx")
    assert before.keys() == after.keys()
    for name, array in before.items():
        assert array.dtype == after[name].dtype and np.array_equal(array, after[name]), name


def test_finetuning_brings_the_heads_int8_logits_nearer_fp32_and_keeps_the_ranges(quantized, tmp_path):
    policy, fp32, _, int8, calibration, _ = quantized
    tuned = tmp_path / "tuned.onnx"
    tuned.write_bytes(int8.read_bytes())
    # a random head hardly looks at its tokens: here the token error is what there is to learn
    settings = QuantizationConfig(finetune_epochs=3, finetune_lr=1e-6, finetune_batch=2, finetune_token_weight=1.0)
    head_before = {k: v.clone() for k, v in policy.state_dict().items()}
    result = finetune_int8_encoder(tuned, fp32, policy, calibration, settings, lambda line: None)
    assert result.samples == len(calibration) and result.steps == 3 * (len(calibration) // 2)
    assert result.token_error_after < 0.9 * result.token_error_before
    assert "head logit MSE" in result.summary() and "token MSE" in result.summary()
    # the policy itself is untouched and still trainable
    assert all(torch.equal(v, policy.state_dict()[k]) for k, v in head_before.items())
    assert all(p.requires_grad for p in policy.decoder.parameters())

    before, after = initializers(int8), initializers(tuned)
    changed = {name for name in before if not np.array_equal(before[name], after[name])}
    assert changed and all(before[name].dtype in (np.int8, np.int32, np.float32) for name in changed)
    activation_scales = {n.input[1] for n in onnx.load(str(int8)).graph.node if n.op_type == "QuantizeLinear"}
    assert not changed & activation_scales, "the calibrated activation ranges are kept"
    assert {n.op_type for n in onnx.load(str(tuned)).graph.node} == {n.op_type for n in onnx.load(str(int8)).graph.node}
    assert run(tuned, calibration.views[0]).shape == run(int8, calibration.views[0]).shape


def test_finetuning_settings_are_checked():
    with pytest.raises(ValueError, match="finetune_lr"):
        QuantizationConfig(finetune_lr=0.1)
    with pytest.raises(ValueError, match="finetune_epochs"):
        QuantizationConfig(finetune_epochs=-1)
    assert dataclasses.replace(QuantizationConfig(), finetune_epochs=0).finetune_epochs == 0
