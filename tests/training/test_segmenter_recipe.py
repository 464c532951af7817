"""lm-train --recipe segmenter: renders with the simulator's labels, a training that learns, and its CLI."""

import json
from pathlib import Path

import cv2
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

TINY = SegmenterRecipeConfig(worlds=40, poses_per_world=4, holdout_worlds=4, image_size=(96, 96),
                             widths=(8, 16, 16, 32, 32), epochs=12, batch_size=16, lr=5e-3, crop=96, workers=1)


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


def test_a_pedestal_share_picks_training_worlds_by_their_chair_and_leaves_the_default_worlds_alone():
    from dataclasses import replace

    from sim.procedural import RandomWorld

    def pedestals(tasks):
        return [RandomWorld.sample(seed).on_pedestal for kind, seed, *_ in tasks if kind == "random"]

    default = world_tasks(TINY)
    assert [seed for _, seed, *_ in default] == [50_000 + i for i in range(TINY.worlds)]  # as every recipe drew them
    assert 0 < sum(pedestals(default)) < TINY.worlds * 0.6
    assert all(pedestals(world_tasks(replace(TINY, pedestal_share=1.0))))
    mostly = world_tasks(replace(TINY, pedestal_share=0.8))
    assert sum(pedestals(mostly)) > 0.6 * len(pedestals(mostly)) and len({seed for _, seed, *_ in mostly}) == TINY.worlds
    held_out = {seed for _, seed, *_ in world_tasks(replace(TINY, pedestal_share=0.8), holdout=True)}
    assert held_out == {seed for _, seed, *_ in world_tasks(TINY, holdout=True)}  # selection worlds unchanged


def test_zooming_out_shrinks_half_the_batches_and_keeps_a_mask_pixel_the_target_mostly_covers():
    from training.segmenter import _zoomed_out

    images = np.zeros((2, 64, 64, 3), np.uint8)
    masks = np.zeros((2, 64, 64), bool)
    masks[:, 16:32, 16:32] = True  # a 16 px square
    masks[:, 40, 40] = True  # one pixel: under half of any pixel it shrinks into
    rng = np.random.default_rng(0)
    shapes = []
    for _ in range(20):
        shrunk, covered = _zoomed_out(images, masks, 0.5, rng)
        shapes.append(covered.shape[1])
        assert shrunk.shape[:3] == covered.shape and 32 <= covered.shape[1] <= 64
        scale = covered.shape[1] / 64
        assert abs(covered[0].sum() - (16 * scale) ** 2) <= 4 * 16 * scale + 4  # the square, shrunk
        if scale <= 0.7:  # the lone pixel covers under half of the pixel it falls in
            beyond = int(np.ceil(34 * scale))
            assert not covered[0, beyond:, beyond:].any()
    assert 64 in shapes and min(shapes) < 64  # about half the batches shrunk
    assert _zoomed_out(images, masks, 1.0, rng)[1] is masks


@pytest.mark.slow
def test_a_short_training_run_beats_a_constant_mask(trained):
    out, result = trained
    best = max(h["held_out_mean_iou"] for h in result["history"])
    assert result["constant_mask_iou"] < 0.01
    assert best > max(0.05, 20 * result["constant_mask_iou"])
    assert out.is_file() and json.dumps(result)  # the history is JSON as lm-train writes it


@pytest.mark.slow
def test_the_written_checkpoint_is_the_selected_epoch(trained):
    from policy.segmenter import load_segmenter
    from training.segmenter import render_worlds

    out, result = trained
    model = load_segmenter(out)
    held = render_worlds(world_tasks(TINY, holdout=True), 1)
    score = mask_iou(predict(model, held.images), held.masks)["mean_iou"]
    best = next(h for h in result["history"] if h["epoch"] == result["selected_epoch"])["held_out_mean_iou"]
    assert score == pytest.approx(best, abs=1e-6)
    assert model.training_info["selected_epoch"] == result["selected_epoch"]
    assert model.training_info["views"] == "mock rig renders"  # what the bundle's manifest will say it saw


def test_a_fine_tuning_that_only_makes_the_start_worse_writes_the_start_back_unchanged():
    import torch

    from policy.segmenter import Segmenter, SegmenterConfig
    from training.segmenter import Renders, fit_segmenter

    torch.manual_seed(0)
    model = Segmenter(SegmenterConfig(widths=(4, 8, 8, 8, 8), input_size=(32, 32)))
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (6, 32, 32, 3), dtype=np.uint8)
    held = Renders(images, predict(model, images))  # the start agrees with its held-out masks exactly
    assert held.masks.any()
    train = Renders(images, ~held.masks)  # and every step of training pulls it the other way
    start = {k: v.clone() for k, v in model.state_dict().items()}
    recipe = SegmenterRecipeConfig(epochs=4, batch_size=6, crop=32, lr=5e-2, workers=1)
    history = fit_segmenter(model, train, held, recipe, lambda text: None, start_scored=True)
    assert [h["epoch"] for h in history] == [0, 1, 2, 3, 4] and history[0]["held_out_mean_iou"] == pytest.approx(1.0)
    assert history[-1]["held_out_mean_iou"] < 1.0  # training did move it, and no epoch beat the start
    assert all(torch.equal(v, start[k]) for k, v in model.state_dict().items())


def test_a_constant_mask_scores_its_overlap_with_the_held_out_masks():
    truth = np.zeros((4, 8, 8), bool)
    truth[:, 2:6, 2:6] = True
    assert constant_mask_iou(truth, truth) == 1.0
    other = np.zeros((2, 8, 8), bool)
    other[:, :2, :2] = True
    assert constant_mask_iou(truth, other) == 0.0


@pytest.mark.parametrize("argv, reason", [
    (["--recipe", "segmenter", "somewhere"], "add --init SEG.pt"),
    (["--recipe", "segmenter", "--init", "seg.pt", "--labels", "labels", "somewhere"], "DATA fine-tunes on recorded"),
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


#: The segmenter of docs/results/2026-12-18-segmenter.md (``lm-train --recipe segmenter``, 100k
#: parameters), kept here so that its masks' geometry can be checked without a half-hour training.
TRAINED = Path(__file__).resolve().parents[1] / "data" / "segmenter.pt"


def test_on_clean_held_out_renders_a_trained_segmenters_geometry_agrees_with_the_oracles(tmp_path):
    """The trained segmenter, exported and run as the runtime runs it (onnxruntime, the world's
    prompt, four views a step), on clean renders of 20 randomised worlds that no training used
    (the goal and four poses around it each): its masks match every chair's, and where the target
    is chosen among them, per pose the geometry features' fused floor point is
    within 0.08 m of the oracle masks' at the median and 0.3 m at p90, its bearing within 1 and 3
    degrees, and both find the target in the same poses but for at most 5% of them."""
    from export.progress import Progress
    from export.segmenter import export_segmenter
    from export.settings import ExportConfig, SegmenterExportConfig
    from policy.segmenter import load_segmenter
    from runtime.segmenter import SegmenterStage
    from runtime.sessions import session_options
    from runtime.settings import InferenceConfig
    from sim.segmenter_iou import feature_agreement, world_renders

    import onnxruntime as ort

    path, entry = export_segmenter(load_segmenter(TRAINED), tmp_path, ExportConfig(
        segmenter=SegmenterExportConfig(try_int8=False)), {}, Progress(quiet=True))
    stage = SegmenterStage(ort.InferenceSession(str(path), session_options(InferenceConfig()),
                                                providers=["CPUExecutionProvider"]), entry)
    images, truth, views, prompt = world_renders("random", (224, 224), 20, seed=1)
    target = world_renders("random", (224, 224), 20, seed=1, category=False)[1]
    stage.set_prompt(prompt)
    predicted = np.zeros_like(truth)
    for start in range(0, len(images), 4):
        chunk = {views[start + i]: images[start + i] for i in range(4)}
        for i, mask in enumerate(stage.masks(chunk, list(chunk)).values()):
            predicted[start + i] = False if mask is None else mask
    # the target's geometry: which chair is the target is the tracker's choice (tests/runtime/
    # test_instances.py), so the masks' components that touch the target's are the ones compared
    near = [cv2.dilate(t.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0 for t in target]
    chosen = np.zeros_like(predicted)
    for i, mask in enumerate(predicted):
        _, labels = cv2.connectedComponents(mask.astype(np.uint8))
        chosen[i] = np.isin(labels, np.unique(labels[near[i] & mask]))
    agreement = feature_agreement(chosen, target, views)
    assert agreement["poses_seen"] >= 80
    assert agreement["poses_found_by_one_side"] <= 0.05 * agreement["poses_seen"]
    assert agreement["floor_point_error_m_p50"] <= 0.08 and agreement["floor_point_error_m_p90"] <= 0.3
    assert agreement["bearing_error_deg_p50"] <= 1.0 and agreement["bearing_error_deg_p90"] <= 3.0
    # against every chair's masks, in rooms with up to three chairs: 0.58 mean, 0.70 pooled at f9b6bdc's
    # segmenter (ba90a6f's, trained before the other chairs' placement was mended, 0.54 and 0.70 here)
    iou = mask_iou(predicted, truth)
    assert iou["mean_iou"] > 0.5 and iou["pooled_iou"] > 0.65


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
    assert result["train_views"] > 0 and result["held_out_views"] > 0
    assert [h["epoch"] for h in result["history"]] == [0, 1, 2]  # the segmenter as given is a candidate too
    tuned = load_segmenter(out)
    assert tuned.config.input_size == (48, 48) and tuned.training_info["views"] == "recordings (fine-tuned from unknown)"
    said = capsys.readouterr().out
    assert ("no epoch beat the segmenter it started from" if result["selected_epoch"] == 0 else "selected epoch") in said


def test_spots_renders_are_greyscale_views_made_by_the_drivers_stitching_at_the_segmenters_input():
    renders = render_world(("random", 3, 2, (64, 64), 1.2, (96, 128)))
    assert renders.images.shape == (8, 64, 64, 3) and renders.masks.shape == (8, 64, 64)
    assert (renders.images[..., 0] == renders.images[..., 2]).all()  # greyscale, repeated as the runtime does
    assert renders.masks[0].any()  # the goal's front view, stitched, shows the chair
    tasks = world_tasks(SegmenterRecipeConfig(worlds=2, holdout_worlds=1, rig="spot", spot_image_size=(96, 128)))
    assert all(task[-1] == (96, 128) for task in tasks)
