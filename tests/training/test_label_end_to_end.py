"""lm-label end to end on short lm-collect recordings of held-out randomised worlds: the stand-in
teacher's labels are the simulator's masks, a local Ray instance writes what the local run writes,
a tiny Grounded SAM2 bundle labels too (a teacher bundle of its models the same), and a distilled student beats the one it started from."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
#: Worlds no recipe trains or selects on (sim/segmenter_iou.py measures from 3,000,000).
SEEDS = 5_000_000  # worlds no recipe uses, and not lm-eval's held-out sweeps


def run(module: str, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, cwd=ROOT,
                            timeout=timeout)
    assert result.returncode == 0, result.stderr[-2000:]
    return result


def collect(out: Path, seed: int, episodes: int) -> Path:
    run("sim.collect", "--world", "random", "--seed", str(seed), "--episodes", str(episodes), "--image-size", "64x64",
        "--max-steps", "30", "--out", str(out))
    return out


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    return collect(tmp_path_factory.mktemp("recorded"), SEEDS, 4)


def frames_of(directory: Path) -> dict[str, dict[str, np.ndarray]]:
    found = {}
    for path in sorted((directory / "frames").rglob("*.npz")):
        with np.load(path) as data:
            found[str(path.relative_to(directory))] = {k: data[k] for k in data.files}
    return found


def test_stand_in_labels_are_the_simulators_masks_at_the_recorded_pose(recordings, tmp_path):
    from runtime.recording import iter_steps
    from training.labels import read_frame, stand_in_renderer

    run("training.label_cli", str(recordings), "--teacher", "stand-in", "--prompt", "chair", "-o", str(tmp_path / "l"),
        "--stride", "3", "-q")
    index = json.loads((tmp_path / "l" / "labels.json").read_text())
    assert index["teacher"]["name"].startswith("simulator stand-in teacher") and index["counts"]["frames"] >= 8
    entry = index["frames"][len(index["frames"]) // 2]
    frame = read_frame(tmp_path / "l" / entry["file"])
    step = next(s for s in iter_steps(entry["recording"]) if s.index == entry["index"])
    from runtime.recording import recording_metadata

    renderer = stand_in_renderer(recording_metadata(entry["recording"])["world"], (64, 64))
    for view, label in frame.labels.items():
        assert np.array_equal(label.mask, renderer.target_mask(view, *step.pose, category=True))
    assert any(label.mask.any() for label in frame.labels.values())


def test_spot_rig_recordings_are_greyscale_and_labelled_through_spots_rig_at_the_recorded_pose(tmp_path):
    from runtime.recording import iter_steps, recording_metadata
    from sim.spot_rig import SpotCameras, spot_world_renderer
    from training.labels import read_frame

    out = tmp_path / "spot"
    run("sim.collect", "--world", "random", "--seed", str(SEEDS + 50), "--episodes", "2", "--rig", "spot",
        "--image-size", "120x160", "--max-steps", "20", "--out", str(out))
    recording = sorted(out.glob("*.mcap"))[0]
    meta = recording_metadata(recording)
    assert (meta["rig"], meta["spot_cameras"]) == ("spot", "greyscale 120x160")
    step = next(iter_steps(recording))
    assert {v: im.ndim for v, im in step.views.items()} == {"front": 2, "left": 2, "right": 2, "back": 2}
    run("training.label_cli", str(out), "--teacher", "stand-in", "--prompt", "chair", "-o", str(tmp_path / "l"),
        "--stride", "3", "-q")
    index = json.loads((tmp_path / "l" / "labels.json").read_text())
    assert index["counts"]["kept_with_target"] > 0
    rig = SpotCameras((120, 160)).rig()
    for entry in index["frames"][:3]:
        frame = read_frame(tmp_path / "l" / entry["file"])
        step = next(s for s in iter_steps(entry["recording"]) if s.index == entry["index"])
        masks = rig.target_masks(spot_world_renderer(rig, recording_metadata(entry["recording"])["world"]), *step.pose,
                                 category=True)
        for view, label in frame.labels.items():
            assert label.mask.shape == frame.views[view].shape and np.array_equal(label.mask, masks[view])


def test_a_spot_rig_recording_whose_views_are_not_the_rigs_is_refused_in_one_line(recordings, tmp_path):
    from runtime.recording import EpisodeRecorder, iter_steps

    step = next(iter_steps(sorted(recordings.glob("*.mcap"))[0]))  # the mock's 64x64 views, said to be Spot's
    with EpisodeRecorder(tmp_path / "r.mcap", metadata={"world": f"random world {SEEDS}", "rig": "spot",
                                                       "spot_cameras": "greyscale 120x160"}) as recorder:
        recorder.views("cam", step.views, 0.0)
        recorder.pose(step.pose, 0.0)
        recorder.json("/decision", {"step": 0, "logits": None, "classes": [1, 1, 1]}, 0.0)
    result = subprocess.run([sys.executable, "-m", "training.label_cli", str(tmp_path / "r.mcap"), "--teacher",
                             "stand-in", "--prompt", "chair", "-o", str(tmp_path / "l"), "-q"],
                            capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert result.returncode == 2 and "not as Spot's rig (greyscale 120x160) assembles it" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr, result.stderr


def test_a_local_ray_instance_writes_what_the_local_run_writes(recordings, tmp_path):
    pytest.importorskip("ray", reason="the [scale] extra")
    common = [str(recordings), "--teacher", "stand-in", "--mask-noise", "--prompt", "chair", "--stride", "2", "-q"]
    local = run("training.label_cli", *common, "-o", str(tmp_path / "local"), "--workers", "2")
    ray = run("training.label_cli", *common, "-o", str(tmp_path / "ray"), "--ray", timeout=600)
    a, b = frames_of(tmp_path / "local"), frames_of(tmp_path / "ray")
    assert a.keys() == b.keys() and len(a) >= 10
    for name in a:
        assert a[name].keys() == b[name].keys()
        assert all(np.array_equal(a[name][k], b[name][k]) for k in a[name]), name
    index = {d: json.loads((tmp_path / d / "labels.json").read_text()) for d in ("local", "ray")}
    assert index["local"]["frames"] == index["ray"]["frames"] and index["local"]["counts"] == index["ray"]["counts"]
    assert index["local"]["counts"]["jump"] > 0  # the noise's dropped views and blobs are caught
    assert local.stdout.split(" in ")[0] == ray.stdout.split(" in ")[0]


def test_a_tiny_grounded_sam2_bundle_labels_a_recording_and_its_teacher_bundle_labels_the_same(
        tiny_gsam2_bundle, tiny_teacher_bundle, recordings, tmp_path):
    from training.labels import read_frame

    common = [str(recordings), "--prompt", "chair", "--stride", "10", "-q", "--set", "label.min_score=0"]
    result = run("training.label_cli", *common, "--teacher", str(tiny_gsam2_bundle), "-o", str(tmp_path / "g"))
    index = json.loads((tmp_path / "g" / "labels.json").read_text())
    assert index["teacher"]["kind"] == "grounded" and len(index["teacher"]["manifest_sha256"]) == 64
    assert index["counts"]["frames"] >= 4 and "kept" in result.stdout
    frame = read_frame(tmp_path / "g" / index["frames"][0]["file"])
    assert set(frame.labels) == {"front", "left", "back", "right"}
    assert all(label.mask.shape == (64, 64) and 0.0 <= label.score <= 1.0 for label in frame.labels.values())

    run("training.label_cli", *common, "--teacher", str(tiny_teacher_bundle), "-o", str(tmp_path / "t"))
    a, b = frames_of(tmp_path / "t"), frames_of(tmp_path / "g")
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[name][k], b[name][k]) for name in a for k in a[name] if k != "meta")
    alone, inside = ([json.loads(bytes(f[name]["meta"]))["scores"] for name in sorted(f)] for f in (a, b))
    assert all(x == pytest.approx(y, abs=1e-6) for x, y in zip(alone, inside))  # the masks: the Teacher's own test
    assert json.loads((tmp_path / "t" / "labels.json").read_text())["teacher"]["name"].startswith(
        "Grounded SAM2 teacher bundle")


def test_a_distilled_student_beats_the_one_it_started_from_on_the_teachers_worlds(tmp_path):
    import torch

    from policy.segmenter import Segmenter, SegmenterConfig, load_segmenter, save_segmenter
    from sim.metrics import mask_iou
    from training.labels import labelled_views
    from training.segmenter import predict, segmenter_recipe
    from training.settings import SegmenterRecipeConfig

    torch.manual_seed(0)
    widths = (8, 16, 16, 32, 32)
    before = save_segmenter(Segmenter(SegmenterConfig(widths=widths, input_size=(64, 64))), tmp_path / "before.pt")
    for name, seed, episodes in (("train", SEEDS + 100, 6), ("test", SEEDS + 200, 3)):
        collect(tmp_path / name, seed, episodes)
        run("training.label_cli", str(tmp_path / name), "--teacher", "stand-in", "--prompt", "chair", "-o",
            str(tmp_path / f"{name}-labels"), "--stride", "1", "-q")
    after = tmp_path / "after.pt"
    recipe = SegmenterRecipeConfig(image_size=(64, 64), widths=widths, epochs=30, batch_size=16, lr=5e-3, crop=64,
                                   workers=1, label_render_worlds=0)
    result = segmenter_recipe(after, recipe, lambda text: None, init=before, labels=tmp_path / "train-labels")
    assert result["teacher"]["held_out_recordings"] >= 1 and result["teacher"]["train_recordings"] >= 1
    info = load_segmenter(after).training_info
    assert info["teacher"]["held_out_teacher_iou"] == pytest.approx(max(h["held_out_mean_iou"] for h in result["history"]))
    assert info["views"].startswith("labels of simulator stand-in teacher")
    def iou(directory: str, path) -> float:
        images, masks, _, _ = labelled_views(tmp_path / directory, (64, 64))
        return mask_iou(predict(load_segmenter(path), images), masks)["mean_iou"]

    # on the teacher's worlds (its labels there) and on worlds neither saw (exact masks); measured
    # here 0.016 -> 0.11 on the first and 0.017 -> 0.03-0.04 on the second (thread counts move the
    # figures a little): six short recordings at 64x64 teach little that carries over
    assert iou("train-labels", after) > iou("train-labels", before) + 0.05
    assert iou("test-labels", after) > iou("test-labels", before)
