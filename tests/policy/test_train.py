"""The training loop and lm-train's command line on a few tiny in-process demonstrations."""

import json

import numpy as np
import pytest
import torch

from policy import load_checkpoint
from sim.collect import main as collect_main
from training.cli import main as train_main


@pytest.fixture(scope="module")
def tiny_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    assert collect_main(["--world", "map1", "--episodes", "4", "--image-size", "32x32", "--target-masks",
                         "--out", str(out)]) == 0
    return out


@pytest.mark.slow  # trains a ResNet18-feature head: 12 s here
def test_a_frozen_encoder_head_trains_and_the_best_epoch_is_kept(tiny_demos, tmp_path, capsys):
    out = tmp_path / "p.pt"
    assert train_main([str(tiny_demos), "-o", str(out), "--image-size", "32x32", "--epochs", "2", "--stride", "6",
                       "--holdout", "0.25", "--pooling", "view", "--set", "batch_size=4"]) == 0
    result = json.loads(out.with_suffix(".json").read_text())
    assert len(result["history"]) == 2 and result["best_epoch"] in (1, 2) and result["held_out_samples"] > 0
    model, config = load_checkpoint(out)
    assert config.pooling == "view" and config.image_size == (32, 32)
    assert not torch.equal(model.token_std, torch.ones_like(model.token_std))  # measured on the training samples
    assert "best epoch" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--token-noise", "-1"], "token_noise must be in [0, 100], not -1.0"),
    (["--int8-noise", "1", "--encoder", "dinov2-s", "--image-size", "28x28"], "static int8 encoder"),
    (["--set", "lr=2"], "lr must be in (0, 1)"),
    (["--set", "epoch=3"], "unknown config key epoch"),
])
def test_bad_settings_are_refused_before_any_episode_is_read(capsys, tmp_path, argv, message):
    assert train_main([str(tmp_path / "none"), "-o", str(tmp_path / "x.pt"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.slow  # builds a tiny SAM2 and DINO: 7 s here
def test_gsam2_training_features_come_from_sam2_embeddings_and_the_recorded_masks(tiny_demos):
    from policy.grounded_features import grounded_features
    from policy.sam2 import load_sam2
    from policy.train import load_episodes
    from tests.conftest import tiny_sam2_config

    data = load_episodes([tiny_demos], ("front", "left", "right", "back"), (32, 32), 6, target_masks=True)
    torch.manual_seed(0)
    sam2 = load_sam2(config=tiny_sam2_config(64))
    tokens, boxes = grounded_features(sam2, data.views[:3], data.masks[:3], (4, 4))
    assert tokens.shape == (3, 1, 256, 4, 4) and boxes.shape == (3, 5)
    found = boxes[:, 4].numpy().astype(bool)
    assert np.array_equal(found, data.masks[:3].any(axis=(1, 2, 3)))
    assert torch.all(tokens[~torch.from_numpy(found)] == 0)
