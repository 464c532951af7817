"""``bench.int8_profile``: where an int8 step's time goes, and its floor on this CPU."""

import json

import pytest

from bench.int8_profile import format_profile, int8_macs, int8_throughputs, main
from tests.conftest import tiny_policy


def torch_conv_macs(policy, views, size):
    """The encoder's convolution multiply-accumulates, counted in torch with forward hooks."""
    import torch

    total = []

    def count(module, _inputs, output):
        kh, kw = module.kernel_size
        total.append(output.numel() * module.in_channels // module.groups * kh * kw)

    hooks = [m.register_forward_hook(count) for m in policy.modules() if isinstance(m, torch.nn.Conv2d)]
    try:
        with torch.no_grad():
            policy.encoder(torch.rand(views, 3, *size))
    finally:
        for hook in hooks:
            hook.remove()
    return sum(total)


@pytest.mark.slow  # exports a ResNet18 bundle: 8 s here
def test_the_floor_counts_the_encoders_convolutions_as_torch_does(tmp_path, images_dir):
    from export.calibration import load_frames
    from export.quantize import quantize_static_encoder
    from tests.export.test_precision import VIEWS, exported_graphs

    policy = tiny_policy("resnet18", seed=4)
    graphs = exported_graphs(policy, tmp_path)
    size = policy.config.image_size
    expected = torch_conv_macs(policy, 4, size)
    int8, total = int8_macs(graphs["encoder"], 4, size)
    assert (int8, total) == (0, expected), "an fp32 graph has no int8 work"
    qdq = tmp_path / "encoder.int8.onnx"
    quantize_static_encoder(graphs["encoder"], qdq, load_frames(images_dir, VIEWS, size, limit=8), "minmax", 8)
    assert int8_macs(qdq, 4, size) == (expected, expected)
    rates = int8_throughputs(side=128, channels=16, pixels=8, runs=2)
    assert sorted(rates) == ["MatMulInteger", "QLinearConv"] and min(rates.values()) > 1e6


@pytest.mark.slow  # exports an int8 bundle and profiles it
def test_an_int8_bundles_step_is_profiled_node_by_node(capsys, resnet_checkpoint, images_dir, tmp_path):
    from tests.export.test_export_cli import run_cli
    from tests.export.test_precision import NO_GATES

    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "int8", "--precision", "int8",
                           "--calibration", images_dir, "-q", "--set", "quantization.finetune_epochs=0", *NO_GATES)
    assert code == 0, err
    assert main([str(tmp_path / "int8"), "--steps", "3", "--json", str(tmp_path / "p.json")]) == 0
    result = json.loads((tmp_path / "p.json").read_text())
    assert result["precision"] == "int8" and result["int8_macs"] == result["conv_macs"] > 0
    assert result["node_ms_by_op"] and sum(result["node_ms_by_op"].values()) > 0 and result["floor_ms"] > 0
    assert "floor" in capsys.readouterr().out and "floor" in format_profile(result)


def test_a_bundle_without_an_encoder_is_refused_in_one_line(capsys, tmp_path):
    assert main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
