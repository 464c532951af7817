"""sim.segmenter_iou: what a segmenter's masks make of a pose, against the simulator's own masks."""

import numpy as np
import pytest

from sim.segmenter_iou import feature_agreement, main, world_renders


@pytest.fixture(scope="module")
def random_world():
    """One held-out randomised world: its goal pose and four poses around it, four views each."""
    return world_renders("random", (64, 64), 1, seed=0)


def test_a_randomised_world_renders_five_poses_of_four_views_with_the_targets_masks(random_world):
    images, masks, views, prompt = random_world
    assert images.shape == (20, 64, 64, 3) and images.dtype == np.uint8
    assert masks.shape == (20, 64, 64) and masks.dtype == bool
    assert views[:4] == views[4:8] and len(set(views[:4])) == 4
    assert prompt == "chair" and masks[:4].any()  # the target is in view at its goal pose


def test_the_oracles_masks_agree_with_themselves_and_a_blind_pose_is_counted_once(random_world):
    _, masks, views, _ = random_world
    same = feature_agreement(masks, masks, views)
    assert same["poses_seen"] >= 1 and same["poses_found_by_one_side"] == 0
    assert same["floor_point_error_m_p50"] == 0 and same["bearing_error_deg_p90"] == 0
    blind = masks.copy()
    blind[:4] = False  # the segmenter finds nothing at the goal pose, where the oracle sees the target
    missed = feature_agreement(blind, masks, views)
    assert missed["poses_found_by_one_side"] == 1 and missed["poses_seen"] == same["poses_seen"]


def test_a_bundle_without_a_segmenter_is_refused_in_one_line(tiny_bundle, capsys):
    assert main(["--model", str(tiny_bundle), "--world", "random"]) == 2
    err = capsys.readouterr().err.strip()
    assert "has no segmenter" in err and "lm-export" in err and len(err.splitlines()) == 1
    assert main(["--model", str(tiny_bundle), "--random-worlds", "0"]) == 2
    assert "--random-worlds must be at least 1" in capsys.readouterr().err


def test_recall_by_chair_counts_each_view_that_shows_the_target_under_its_chair_kind():
    from pathlib import Path

    from sim.procedural import RandomWorld
    from sim.segmenter_iou import recall_by_chair

    bundle = Path(__file__).resolve().parents[2] / "runtime" / "bundled" / "object-centric"
    seeds = range(4_100_000, 4_100_003)
    found, empty = recall_by_chair(bundle, seeds.start, len(seeds), (224, 224), 0.5, 20)
    rows = {r["chair"]: r for r in found}
    assert set(rows) == {"on a pedestal", "on four legs"} and empty["views"] == 0  # no closer look asked for
    kinds = {"on a pedestal" if RandomWorld.sample(s).on_pedestal else "on four legs" for s in seeds}
    assert {kind for kind, r in rows.items() if r["views"]} == kinds  # every world's target seen, under its kind
    assert all(0 <= r["mean_recall"] <= 1 and 0 <= r["missed_views"] <= r["views"] for r in rows.values() if r["views"])


def test_a_closer_look_is_counted_among_the_views_missed_and_the_views_that_show_no_chair(tmp_path, capsys):
    import json
    from pathlib import Path

    bundle = Path(__file__).resolve().parents[2] / "runtime" / "bundled" / "object-centric"
    out = tmp_path / "recall.json"
    assert main(["--model", str(bundle), "--by-chair", "4100000+2", "--zoom", "2", "--radius", "2.2",
                 "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert all(0 <= r["found_by_closer_look"] <= r["missed_views"] for r in figures["rows"])
    empty = figures["no_chair"]
    assert empty["views"] > 0 and 0 <= empty["false_at_input_size"] <= empty["views"]
    assert 0 <= empty["false_in_closer_look"] <= empty["views"]
    assert "found by a 2x closer look" in capsys.readouterr().out
    assert main(["--model", str(bundle), "--zoom", "2"]) == 2
    assert "go with --by-chair" in capsys.readouterr().err


@pytest.mark.parametrize("text", ["50000+3", "4100000+0", "4999999+2", "4100000", "x+1"])
def test_by_chair_takes_held_out_worlds_only_in_one_line(text, capsys):
    assert main(["--model", "unused", "--by-chair", text]) == 2
    err = capsys.readouterr().err.strip()
    assert "give FIRST+COUNT of held-out randomised worlds" in err and len(err.splitlines()) == 1


def test_spots_rig_renders_its_four_assembled_greyscale_views_and_the_shipped_segmenter_is_measured_on_them(tmp_path):
    import json
    from pathlib import Path

    from sim.spot_rig import SpotCameras

    images, masks, views, _ = world_renders("random", (64, 64), 1, seed=0, spot=SpotCameras((60, 80)))
    assert len(images) == len(masks) == 20 and views[:4] == views[4:8]
    assert all(image.ndim == 2 and image.shape == mask.shape for image, mask in zip(images, masks))
    assert images[views.index("front")].shape[1] > 80 and masks[:4][views.index("front")].any()  # the stitched front
    bundle = Path(__file__).resolve().parents[2] / "runtime" / "bundled" / "object-centric"
    assert main(["--model", str(bundle), "--world", "random", "--random-worlds", "1", "--rig", "spot",
                 "--spot-image-size", "60x80", "--json", str(tmp_path / "iou.json")]) == 0
    row = json.loads((tmp_path / "iou.json").read_text())[0]
    assert row["views"] == 20 and 0 <= row["mean_iou"] <= 1 and set(row["per_view_mean_iou"]) == set(views[:4])


def test_rig_options_are_checked_in_one_line(capsys):
    assert main(["--model", "unused", "--rgb"]) == 2
    assert "use it with --rig spot" in capsys.readouterr().err
    assert main(["--model", "unused", "--rig", "spot", "--by-chair", "4100000+3"]) == 2
    assert "leave out --rig spot" in capsys.readouterr().err
    assert main(["--model", "unused", "--rig", "spot", "--spot-image-size", "8x8"]) == 2
    assert "each side must be 16 to 4096 px" in capsys.readouterr().err
