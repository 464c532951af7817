"""lm-collect records expert episodes; lm-train learns from them better than chance."""

import json

import pytest
import torch

from sim.collect import main as collect_main
from policy import load_checkpoint
from training.cli import main as train_main
from runtime.recording import read_episode


@pytest.fixture(scope="module")
def demonstrations(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    assert collect_main(["--world", "map1", "--episodes", "16", "--out", str(out), "--image-size", "64x64"]) == 0
    return out


def test_lm_collect_records_expert_episodes_that_reach_the_goal(demonstrations):
    index = json.loads((demonstrations / "index.json").read_text())
    assert len(index["episodes"]) == 16 and all(e["reached"] for e in index["episodes"])
    episode = read_episode(sorted(demonstrations.glob("*.mcap"))[0])
    assert len(episode.steps) == len(episode.classes) == len(episode.poses) > 2
    assert episode.classes[-1] == (1, 1, 1) and episode.classes[-2] == (1, 1, 1)  # it ends by stopping twice
    assert set(episode.goal) == {"front", "left", "right", "back"}


def test_lm_train_beats_chance_on_held_out_episodes_and_writes_a_checkpoint(demonstrations, tmp_path):
    out = tmp_path / "policy.pt"
    code = train_main([str(demonstrations), "-o", str(out), "--image-size", "64x64", "--epochs", "6",
                       "--holdout", "0.25", "--lr", "3e-4", "--seed", "1"])
    assert code == 0
    result = json.loads(out.with_suffix(".json").read_text())
    best = result["history"][result["best_epoch"] - 1]
    assert result["held_out_samples"] > 0
    # chance is 1/3 per head and 1/27 for all three heads at once
    assert sum(best["held_out_per_head"]) / 3 > 0.5
    assert best["held_out_all_three"] > 1 / 27
    assert out.with_suffix(".png").stat().st_size > 1000  # the loss / accuracy plot
    model, config = load_checkpoint(out)
    assert config.image_size == (64, 64)
    # the head standardises tokens with statistics measured on the training samples
    assert not torch.equal(model.token_std, torch.ones_like(model.token_std))


def test_lm_train_takes_view_pooling_and_a_cache_made_for_another_head(demonstrations, tmp_path):
    cache = tmp_path / "features.pt"
    common = [str(demonstrations), "--image-size", "64x64", "--epochs", "1", "--cache", str(cache)]
    assert train_main(common + ["-o", str(tmp_path / "p.pt")]) == 0
    # the cached features depend on the encoder only: another pooling or attention reuses them
    assert train_main(common + ["-o", str(tmp_path / "v.pt"), "--pooling", "view", "--attention", "bi"]) == 0
    model, config = load_checkpoint(tmp_path / "v.pt")
    assert (config.pooling, config.attention) == ("view", "bi")
    assert model.decoder[0].in_features == 2 * 4 * 512


def test_token_noise_changes_training_and_is_recorded(demonstrations, tmp_path, capsys):
    common = [str(demonstrations), "--image-size", "64x64", "--epochs", "1", "--seed", "3",
              "--cache", str(tmp_path / "features.pt")]
    assert train_main(common + ["-o", str(tmp_path / "plain.pt")]) == 0
    assert train_main(common + ["-o", str(tmp_path / "noisy.pt"), "--token-noise", "0.3"]) == 0
    plain, _ = load_checkpoint(tmp_path / "plain.pt")
    noisy, _ = load_checkpoint(tmp_path / "noisy.pt")
    # same data, seed and cached features: only the noise on the training tokens differs
    assert torch.equal(plain.token_std, noisy.token_std)
    assert not torch.equal(plain.decoder[0].weight, noisy.decoder[0].weight)
    assert json.loads((tmp_path / "noisy.json").read_text())["token_noise"] == 0.3
    capsys.readouterr()
    assert train_main(common + ["-o", str(tmp_path / "bad.pt"), "--token-noise", "-1"]) == 2
    err = capsys.readouterr().err
    assert "token_noise must be in [0, 100], not -1.0" in err and "Traceback" not in err


def test_int8_noise_trains_on_the_int8_encoders_own_errors_and_is_recorded(demonstrations, tmp_path, capsys):
    common = [str(demonstrations), "--image-size", "64x64", "--epochs", "1", "--seed", "3",
              "--cache", str(tmp_path / "features.pt")]
    assert train_main(common + ["-o", str(tmp_path / "plain.pt")]) == 0
    capsys.readouterr()
    assert train_main(common + ["-o", str(tmp_path / "int8.pt"), "--int8-noise", "2"]) == 0
    err = capsys.readouterr().err
    assert "int8 token errors of" in err and "minmax calibration" in err and "added x2.0" in err
    plain, _ = load_checkpoint(tmp_path / "plain.pt")
    noisy, _ = load_checkpoint(tmp_path / "int8.pt")
    assert torch.equal(plain.token_std, noisy.token_std)
    assert not torch.equal(plain.decoder[0].weight, noisy.decoder[0].weight)
    assert json.loads((tmp_path / "int8.json").read_text())["int8_noise"] == 2.0
    for bad, message in ((["--int8-noise", "-1"], "int8_noise must be in [0, 100], not -1.0"),
                         (["--int8-noise", "1", "--train-encoder"], "drop it with --train-encoder")):
        assert train_main(common + ["-o", str(tmp_path / "bad.pt"), *bad]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err


def test_the_feature_cache_is_reused_and_refused_for_other_data(demonstrations, tmp_path, capsys):
    cache = tmp_path / "features.pt"
    args = [str(demonstrations), "-o", str(tmp_path / "a.pt"), "--image-size", "64x64", "--epochs", "1", "--cache", str(cache)]
    assert train_main(args) == 0 and cache.is_file()
    capsys.readouterr()
    assert train_main(args) == 0
    assert "loaded cached features" in capsys.readouterr().err
    assert train_main(args + ["--stride", "2"]) == 2  # another sample set: a clear error, not stale features
    assert "feature cache" in capsys.readouterr().err


@pytest.fixture(scope="module")
def masked_demonstrations(tmp_path_factory):
    out = tmp_path_factory.mktemp("masked")
    assert collect_main(["--world", "map1", "--episodes", "8", "--out", str(out), "--image-size", "64x64",
                         "--target-masks"]) == 0
    return out


@pytest.fixture(scope="module")
def sam2_dir(tmp_path_factory):
    from policy.sam2 import load_sam2
    from tests.conftest import tiny_sam2_config

    directory = tmp_path_factory.mktemp("sam2") / "sam2"
    torch.manual_seed(0)
    load_sam2(config=tiny_sam2_config()).save_pretrained(directory)
    return directory


def test_lm_collect_records_each_views_target_mask_losslessly(masked_demonstrations):
    episode = read_episode(sorted(masked_demonstrations.glob("*.mcap"))[0])
    assert {"front_target", "left_target", "right_target", "back_target"} <= set(episode.goal)
    goal_mask = episode.goal["front_target"]
    assert goal_mask.shape == (64, 64) and set(goal_mask.ravel().tolist()) <= {0, 255}
    assert (goal_mask > 0).any()  # at the goal pose the chair is in front of the robot
    assert all("front_target" in step for step in episode.steps)


def test_lm_train_trains_the_gsam2_head_on_masked_sam2_features(masked_demonstrations, sam2_dir, tmp_path):
    out = tmp_path / "gsam2.pt"
    code = train_main([str(masked_demonstrations), "-o", str(out), "--encoder", "gsam2-head", "--sam2-dir", str(sam2_dir),
                       "--epochs", "2", "--holdout", "0.25", "--pooling", "view", "--cache", str(tmp_path / "c.pt")])
    assert code == 0
    model, config = load_checkpoint(out)
    assert config.encoder == "gsam2-head" and config.box_inputs
    assert model.decoder[0].in_features == 2 * 256 + 2 * 5  # pooled tokens and the two object boxes
    saved = torch.load(tmp_path / "c.pt", weights_only=True)
    assert saved["boxes"].shape[1] == 5 and saved["boxes"][:, 4].mean() > 0.5  # the target is mostly in view


def test_gsam2_training_without_recorded_masks_is_refused(demonstrations, sam2_dir, tmp_path, capsys):
    code = train_main([str(demonstrations), "-o", str(tmp_path / "g.pt"), "--encoder", "gsam2-head",
                       "--sam2-dir", str(sam2_dir), "--epochs", "1"])
    assert code == 2 and "--target-masks" in capsys.readouterr().err
