"""A geometry bundle through lm-eval: oracle masks from the mock, the same with --mask-noise, and a
bundle with its own segmenter, with no oracle anywhere."""

import json
import os
import subprocess
import sys

import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def geometry_bundle(tmp_path_factory):
    from export.bundle import export_bundle
    from policy.config import PolicyConfig
    from policy.model import build_policy
    from sim.rig import mock_geometry_spec

    torch.manual_seed(0)
    spec = mock_geometry_spec()
    model = build_policy(PolicyConfig(encoder="geometry", geometry=spec, views=spec.views, hidden_dim=32,
                                      decoder_layers=2))
    out = tmp_path_factory.mktemp("geometry") / "bundle"
    export_bundle(model, out)
    return str(out)


@pytest.fixture(scope="module")
def segmenter_bundle(tmp_path_factory):
    from export.bundle import export_bundle
    from export.settings import ExportConfig, SegmenterExportConfig
    from policy.config import PolicyConfig
    from policy.model import build_policy
    from policy.segmenter import Segmenter, SegmenterConfig
    from sim.rig import mock_geometry_spec

    torch.manual_seed(0)
    spec = mock_geometry_spec()
    model = build_policy(PolicyConfig(encoder="geometry", geometry=spec, views=spec.views, hidden_dim=32,
                                      decoder_layers=2))
    segmenter = Segmenter(SegmenterConfig(widths=(4, 8, 8, 8, 8))).eval()
    with torch.no_grad():
        segmenter.classifier.bias.fill_(0.0)  # random weights: about half of each view, so the goal "shows" it
    out = tmp_path_factory.mktemp("geometry-seg") / "bundle"
    export_bundle(model, out, ExportConfig(segmenter=SegmenterExportConfig(try_int8=False)), segmenter=segmenter)
    return str(out)


def test_lm_eval_runs_a_geometry_bundle_on_its_own_segmenters_masks(segmenter_bundle, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sim.eval_cli", "--world", "map5", "--model", segmenter_bundle, "--episodes", "1",
         "--out", tmp_path, "--set", "safety.max_episode_s=3"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "masks from the bundle's segmenter (chair)" in result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["summary"]["episodes"] == 1 and report["mask_noise"] is False


@pytest.mark.parametrize("noise", [False, True])
def test_lm_eval_runs_a_geometry_bundle_on_the_mocks_masks(geometry_bundle, tmp_path, noise):
    result = subprocess.run(
        [sys.executable, "-m", "sim.eval_cli", "--world", "map3", "--model", geometry_bundle, "--episodes", "2",
         "--out", tmp_path, "--set", "grounding.source=oracle", "--set", "safety.max_episode_s=3",
         *(["--mask-noise"] if noise else [])], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr  # with noise, the second episode draws its goal afresh
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["summary"]["episodes"] == 2 and report["mask_noise"] is noise
    assert "object geometry" in result.stderr
    assert report["episodes"][0]["outcome"] in ("reached", "aborted", "max_steps", "timeout"), report["episodes"][0]


def test_without_oracle_masks_a_geometry_bundle_is_refused_in_one_line(geometry_bundle, tmp_path):
    result = subprocess.run([sys.executable, "-m", "sim.eval_cli", "--world", "map2", "--model", geometry_bundle,
                             "--episodes", "1", "--out", tmp_path], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "grounding.source=oracle" in result.stderr


def test_lm_run_drives_the_mock_with_a_geometry_bundle_and_records_it(geometry_bundle, tmp_path):
    record = tmp_path / "run.mcap"
    result = subprocess.run(
        [sys.executable, "-m", "runtime.cli", "--mock", "--model", geometry_bundle, "--steps", "5",
         "--set", "grounding.source=oracle", "--record", str(record)],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "object geometry" in result.stderr and record.stat().st_size > 1000
