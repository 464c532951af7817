"""lm-train --recipe segmenter: renders with the simulator's labels, a training that learns, and its CLI."""

import json

import numpy as np
import pytest

from configs.errors import UserError
from sim.metrics import mask_iou
from training.segmenter import (
    constant_mask_iou,
    predict,
    render_world,
    segmenter_recipe,
    world_tasks,
)
from training.settings import SegmenterRecipeConfig

TINY = SegmenterRecipeConfig(worlds=24, poses_per_world=4, holdout_worlds=4, image_size=(64, 64),
                             widths=(4, 8, 16, 16, 16), epochs=5, batch_size=8, lr=5e-3, crop=48, workers=1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("segmenter") / "segmenter.pt"
    return out, segmenter_recipe(out, TINY, lambda text: None)


def test_renders_pair_every_view_with_the_simulators_mask_of_the_target():
    renders = render_world(("random", 3, 2, (64, 64), 1.2))
    assert renders.images.shape == (8, 64, 64, 3) and renders.images.dtype == np.uint8
    assert renders.masks.shape == (8, 64, 64) and renders.masks.dtype == bool
    assert renders.masks[:4].any()  # the first pose is the goal: the chair is in view
    assert not renders.masks.all((1, 2)).any()


def test_training_and_held_out_worlds_never_share_a_seed_and_never_touch_the_evaluation_worlds():
    train, held = world_tasks(TINY), world_tasks(TINY, holdout=True)
    assert not {t[1] for t in train} & {t[1] for t in held}
    assert {t[0] for t in train + held} <= {"random", "map1"}


@pytest.mark.slow
def test_a_short_training_run_beats_a_constant_mask(trained):
    out, result = trained
    best = max(h["held_out_mean_iou"] for h in result["history"])
    assert result["constant_mask_iou"] < 0.05
    assert best > max(0.1, 3 * result["constant_mask_iou"])
    assert out.is_file() and json.dumps(result)  # the history is JSON as lm-train writes it


@pytest.mark.slow
def test_the_written_checkpoint_is_the_selected_epoch(trained):
    from policy.segmenter import load_segmenter
    from training.segmenter import render_worlds

    out, result = trained
    model = load_segmenter(out)
    held = render_worlds(world_tasks(TINY, holdout=True), 1)
    score = mask_iou(predict(model, held.images), held.masks)["mean_iou"]
    best = result["history"][result["selected_epoch"] - 1]["held_out_mean_iou"]
    assert score == pytest.approx(best, abs=1e-6)
    assert model.training_info["selected_epoch"] == result["selected_epoch"]


def test_a_constant_mask_scores_its_overlap_with_the_held_out_masks():
    truth = np.zeros((4, 8, 8), bool)
    truth[:, 2:6, 2:6] = True
    assert constant_mask_iou(truth, truth) == 1.0
    other = np.zeros((2, 8, 8), bool)
    other[:, :2, :2] = True
    assert constant_mask_iou(truth, other) == 0.0


@pytest.mark.parametrize("argv, reason", [
    (["--recipe", "segmenter", "somewhere"], "add --init SEG.pt"),
    (["--recipe", "segmenter", "--init", "seg.pt"], "pass their directories as DATA"),
    (["--recipe", "object-centric", "--init", "seg.pt"], "--init is for --recipe segmenter"),
    (["data", "--init", "seg.pt"], "use it with --recipe segmenter"),
])
def test_the_cli_refuses_inconsistent_arguments_in_one_line(argv, reason, tmp_path, capsys):
    from training.cli import main

    assert main([*argv, "-o", str(tmp_path / "out.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert reason in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out.pt").exists()


def test_fine_tuning_needs_two_recorded_episodes(tmp_path):
    from training.segmenter import recorded_renders

    with pytest.raises(UserError, match="no .mcap episodes"):
        recorded_renders([tmp_path], (64, 64), 0.2, 0)


@pytest.mark.slow
def test_on_clean_renders_the_segmenters_geometry_features_agree_with_the_oracles():
    """A segmenter that has learnt a world's chair (trained on 40 poses of three worlds, tested at
    other poses of them) gives the geometry features the head was trained on: every pose's fused
    floor point within 0.25 m of the oracle's (median within 0.1 m), its bearing within 5 degrees
    (median 2), and the same views found."""
    import torch

    from policy.segmenter import Segmenter, SegmenterConfig
    from runtime.geometry import geometry_features
    from runtime.target_track import TargetTracker
    from sim.rig import mock_geometry_spec
    from sim.segmenter_iou import fused_point
    from training.segmenter import Renders, fit_segmenter

    size = (112, 112)
    worlds = [("random", seed, 40, size, 1.2) for seed in (11, 12, 13)]
    train = Renders.join([render_world(w) for w in worlds])
    test = Renders.join([render_world(("random", seed, 48, size, 1.2)) for seed in (11, 12, 13)])
    keep = np.ones(len(test), bool)
    keep[[i for start in range(0, len(test), 48 * 4) for i in range(start, start + 40 * 4)]] = False  # poses 41-48
    test = Renders(test.images[keep], test.masks[keep])
    recipe = SegmenterRecipeConfig(image_size=size, epochs=30, batch_size=16, lr=4e-3, crop=96, workers=1)
    torch.manual_seed(0)
    model = Segmenter(SegmenterConfig(input_size=size))
    fit_segmenter(model, train, test, recipe, lambda text: None)
    predicted = predict(model, test.images)
    spec = mock_geometry_spec()
    tracker = TargetTracker(spec)
    errors, bearings = [], []
    for start in range(0, len(test), 4):
        sides = [geometry_features(tracker.select({v: m[start + i] if m[start + i].any() else None
                                                   for i, v in enumerate(spec.views)}), spec)
                 for m in (predicted, test.masks)]
        found = [s[[k * spec.view_features for k in range(4)]] for s in sides]  # each view's found flag
        assert np.array_equal(found[0], found[1])
        if found[1].any():
            ours, oracle = fused_point(sides[0]), fused_point(sides[1])
            errors.append(float(np.hypot(*(ours - oracle))))
            turn = np.arctan2(ours[1], ours[0]) - np.arctan2(oracle[1], oracle[0])
            bearings.append(abs(float(np.degrees(np.angle(np.exp(1j * turn))))))
    assert len(errors) >= 20
    assert max(errors) <= 0.25 and np.median(errors) <= 0.1
    assert max(bearings) <= 5.0 and np.median(bearings) <= 2.0


def test_lm_train_fine_tunes_a_segmenter_on_recorded_episodes_with_masks(tmp_path, capsys):
    from policy.segmenter import Segmenter, SegmenterConfig, load_segmenter, save_segmenter
    from sim.collect import main as collect_main
    from training.cli import main as train_main

    demos = tmp_path / "demos"
    assert collect_main(["--world", "map1", "--episodes", "3", "--image-size", "48x48", "--target-masks",
                         "--max-steps", "6", "--out", str(demos)]) == 0
    capsys.readouterr()
    start = save_segmenter(Segmenter(SegmenterConfig(widths=(4, 8, 8, 8, 8), input_size=(48, 48))), tmp_path / "seg.pt")
    out = tmp_path / "tuned.pt"
    assert train_main(["--recipe", "segmenter", "--init", str(start), str(demos), "-o", str(out),
                       "--set", "segmenter.epochs=2", "--set", "segmenter.batch_size=8", "--set", "segmenter.crop=32"]) == 0
    result = json.loads(out.with_suffix(".json").read_text())
    assert result["init"] == str(start) and result["recordings"] == [str(demos)]
    assert result["train_views"] > 0 and result["held_out_views"] > 0 and len(result["history"]) == 2
    assert load_segmenter(out).config.input_size == (48, 48)
    assert "selected epoch" in capsys.readouterr().out
