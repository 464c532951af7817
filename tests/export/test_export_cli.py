"""``lm-export`` from the command line: the happy paths and every bad input's one-line error."""

import json
import subprocess
import sys

import pytest
import torch

from export import graphs
from export.bundle import export_bundle
from export.cli import main
from export.settings import ExportConfig
from policy import save_checkpoint
from configs.errors import UserError
from tests.conftest import tiny_policy


@pytest.fixture(scope="module")
def head_checkpoint(tmp_path_factory):
    return save_checkpoint(tiny_policy("gsam2-head"), tmp_path_factory.mktemp("ckpt") / "gsam2.pt")


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_error(code, err, fragment):
    assert code == 2
    lines = [line for line in err.splitlines() if line.startswith("lm-export: error:")]
    assert len(lines) == 1, err
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err


def test_a_checkpoint_becomes_a_bundle(capsys, head_checkpoint, tmp_path):
    code, out, err = run_cli(capsys, head_checkpoint, "-o", tmp_path / "bundle")
    assert code == 0, err
    assert "wrote" in out and (tmp_path / "bundle" / "manifest.json").is_file()
    assert "comparing onnxruntime with PyTorch" in err  # the progress display
    manifest = json.loads((tmp_path / "bundle" / "manifest.json").read_text())
    weights = manifest["weights"]
    assert f"sharing weights.bin ({weights['bytes'] / 1e6:.1f} MB, {weights['inline_bytes'] / 1e6:.1f} MB had" in out
    assert manifest["source"]["sha256"]


@pytest.mark.slow
def test_exporting_again_into_the_same_bundle_replaces_it(capsys, head_checkpoint, tmp_path):
    assert run_cli(capsys, head_checkpoint, "-o", tmp_path / "b", "-q")[0] == 0
    assert run_cli(capsys, head_checkpoint, "-o", tmp_path / "b", "-q")[0] == 0


@pytest.mark.slow
def test_a_bare_state_dict_exports_with_the_architecture_on_the_command_line(capsys, tmp_path):
    policy = tiny_policy("resnet18", "bi")
    bare = tmp_path / "bare.pt"
    torch.save({f"module.{k}": v for k, v in policy.state_dict().items()}, bare)
    code, _, err = run_cli(capsys, bare, "--encoder", "resnet18", "--attention", "bi",
                           "--image-size", "64x64", "-o", tmp_path / "b", "-q")
    assert code == 0, err
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["attention"] == "bi" and manifest["input"]["height"] == 64


@pytest.mark.slow
def test_a_view_pooling_policy_with_token_statistics_exports_within_parity(capsys, tmp_path):
    policy = tiny_policy("resnet18", pooling="view")
    policy.set_token_statistics(1.5 + 2.0 * torch.randn(16, *policy.config.token_shape))
    code, _, err = run_cli(capsys, save_checkpoint(policy, tmp_path / "v.pt"), "-o", tmp_path / "b", "-q")
    assert code == 0, err
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["pooling"] == "view" and manifest["policy_config"]["pooling"] == "view"
    assert manifest["parity"]["max_abs_logit_diff"] <= 1e-4


@pytest.mark.slow
def test_the_opset_can_be_chosen(capsys, head_checkpoint, tmp_path):
    assert run_cli(capsys, head_checkpoint, "--opset", "20", "-o", tmp_path / "b", "-q")[0] == 0
    assert json.loads((tmp_path / "b" / "manifest.json").read_text())["opset"] == 20


def test_a_missing_checkpoint(capsys, tmp_path):
    assert_one_line_error(*run_cli(capsys, tmp_path / "nope.pt")[::2], "does not exist")


def test_a_directory_instead_of_a_checkpoint(capsys, tmp_path):
    assert_one_line_error(*run_cli(capsys, tmp_path)[::2], "is not a file")


def test_a_file_that_is_not_a_checkpoint(capsys, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x89PNG not a checkpoint")
    assert_one_line_error(*run_cli(capsys, junk)[::2], "not a PyTorch checkpoint")


def test_an_unknown_format_version(capsys, tmp_path):
    path = tmp_path / "v2.pt"
    torch.save({"format": "lastmeter.policy/2", "config": {}, "state_dict": {}}, path)
    assert_one_line_error(*run_cli(capsys, path)[::2], "lastmeter.policy/2")


@pytest.mark.slow
def test_a_state_dict_that_does_not_match_names_its_keys(capsys, tmp_path):
    path = tmp_path / "dino.pt"
    torch.save(tiny_policy("dinov2-s").state_dict(), path)
    code, _, err = run_cli(capsys, path, "--encoder", "resnet18", "--image-size", "64")
    assert_one_line_error(code, err, "missing (first: encoder.conv1.weight)")
    assert "unexpected (first: encoder.model.embeddings" in err


@pytest.mark.slow  # a tiny DINOv2 to refuse: 9 s here
def test_an_image_size_the_encoder_cannot_take(capsys, tmp_path):
    path = save_checkpoint(tiny_policy("dinov2-s"), tmp_path / "d.pt")
    assert_one_line_error(*run_cli(capsys, path, "--image-size", "30x30")[::2], "multiple of 14")


def test_an_image_size_that_is_not_one(capsys, head_checkpoint):
    assert_one_line_error(*run_cli(capsys, head_checkpoint, "--image-size", "big")[::2], "HEIGHTxWIDTH")


def test_an_output_directory_that_holds_something_else(capsys, head_checkpoint, tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "thesis.pdf").write_text("keep me")
    assert_one_line_error(*run_cli(capsys, head_checkpoint, "-o", tmp_path / "out")[::2], "not a model bundle")
    assert (tmp_path / "out" / "thesis.pdf").read_text() == "keep me"


def test_a_malformed_config_value(capsys, head_checkpoint, tmp_path):
    code, _, err = run_cli(capsys, head_checkpoint, "--set", "parity.samples=many", "-o", tmp_path / "b")
    assert_one_line_error(code, err, "parity.samples must be an integer")


@pytest.mark.slow
def test_a_bundle_that_fails_parity_is_not_written_and_says_by_how_much(monkeypatch, tmp_path):
    # An exported head that is off by 1e-3 from the eager model the parity check compares with.
    original = graphs.HeadGraph.forward

    def off_by_a_little(self, current_tokens, goal_tokens):
        return original(self, current_tokens, goal_tokens) + 1e-3

    monkeypatch.setattr(graphs.HeadGraph, "forward", off_by_a_little)
    with pytest.raises(UserError, match=r"exceeds 0\.0001 by 0\.0009") as err:
        export_bundle(tiny_policy("gsam2-head", object_box=False), tmp_path / "b", ExportConfig())
    assert "bundle not written" in str(err.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_the_console_script_exits_2_without_a_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "export.cli", str(tmp_path / "missing.pt")], capture_output=True, text=True
    )
    assert_one_line_error(result.returncode, result.stderr, "does not exist")


def test_a_detector_choice_for_a_policy_without_grounding_is_refused(capsys, tmp_path):
    checkpoint = save_checkpoint(tiny_policy("resnet18"), tmp_path / "r.pt")
    code, _, err = run_cli(capsys, str(checkpoint), "-o", str(tmp_path / "b"), "--detector", "owlv2", "-q")
    assert_one_line_error(code, err, "--detector belongs to gsam2-head policies")


@pytest.mark.parametrize("argv, fragment", [
    ([], "pass the policy checkpoint to export (lm-export CKPT.pt), or --teacher"),
    (["--teacher", "head.pt", "--sam2-dir", "s", "--detector-dir", "d", "-o", "t"], "drop CKPT.pt"),
    (["--teacher", "--sam2-dir", "s", "--detector-dir", "d", "--segmenter", "seg.pt", "-o", "t"], "drop --segmenter"),
    (["--teacher", "--sam2-dir", "s", "--detector-dir", "d", "--image-size", "64x64", "-o", "t"], "drop --image-size"),
    (["--teacher", "--sam2-dir", "s", "--detector-dir", "d", "--precision", "int8", "-o", "t"], "fp32 graphs only"),
    (["--teacher", "--detector-dir", "d", "-o", "t"], "a teacher bundle needs --sam2-dir DIR"),
    (["--teacher", "-o", "t"], "needs --sam2-dir and --detector-dir DIR"),
    (["--teacher", "--sam2-dir", "s", "--detector-dir", "d"], "pass -o DIR"),
], ids=["nothing", "with-checkpoint", "with-segmenter", "with-image-size", "int8", "no-sam2", "no-models", "no-output"])
def test_a_teacher_export_with_the_wrong_arguments_is_one_line_before_anything_loads(capsys, argv, fragment):
    code, _, err = run_cli(capsys, *argv)
    assert_one_line_error(code, err, fragment)


def test_a_teacher_export_into_a_directory_of_other_files_is_refused_before_loading(capsys, tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("mine")
    code, _, err = run_cli(capsys, "--teacher", "--sam2-dir", tmp_path / "nope", "--detector-dir", tmp_path / "nope",
                           "-o", tmp_path / "out")
    assert_one_line_error(code, err, "already holds files that are not a model bundle")
