"""lm-train --recipe object-centric, tiny: randomised collection, one DAgger round, selection."""

import json

import torch

from policy.checkpoint import load_checkpoint
from training.cli import main

TINY = ["recipe.episodes=16", "recipe.dagger_rounds=1", "recipe.dagger_episodes=6", "recipe.holdout_worlds=4",
        "recipe.workers=1", "recipe.epochs=8", "recipe.round_epochs=2", "recipe.max_steps=60",
        "recipe.image_size=[64, 64]"]


def test_a_tiny_recipe_run_learns_above_chance_and_writes_a_geometry_checkpoint(tmp_path, capsys):
    out = tmp_path / "oc.pt"
    assert main(["--recipe", "object-centric", "-o", str(out), *[f"--set={o}" for o in TINY]]) == 0
    result = json.loads(out.with_suffix(".json").read_text())
    assert [r["round"] for r in result["history"]] == [0, 1]
    assert result["history"][1]["samples"] > result["history"][0]["samples"]  # DAgger aggregated its states
    chosen = result["history"][result["selected_round"]]
    assert chosen["held_out_step_accuracy"] > 1 / 27  # all three heads right, above chance
    model, config = load_checkpoint(out)
    assert config.encoder == "geometry" and config.geometry.views == ("front", "left", "right", "back")
    assert "selected round" in capsys.readouterr().out
    again = tmp_path / "again.pt"  # the same settings and seed: the same checkpoint
    assert main(["--recipe", "object-centric", "-o", str(again), *[f"--set={o}" for o in TINY]]) == 0
    twin, _ = load_checkpoint(again)
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), twin.state_dict().values()))


def test_the_recipe_takes_no_data_arguments(tmp_path, capsys):
    assert main(["data", "--recipe", "object-centric", "-o", str(tmp_path / "x.pt")]) == 2
    err = capsys.readouterr().err
    assert "drop the DATA" in err and "Traceback" not in err


def test_the_recipe_on_spots_rig_learns_from_views_made_as_the_driver_makes_them(tmp_path, capsys):
    out = tmp_path / "spot.pt"
    tiny = [o for o in TINY if not o.startswith("recipe.dagger_rounds")] + ["recipe.dagger_rounds=0",
                                                                          "recipe.spot_image_size=[96, 128]"]
    assert main(["--recipe", "object-centric", "--rig", "spot", "-o", str(out), *[f"--set={o}" for o in tiny]]) == 0
    _, config = load_checkpoint(out)
    assert config.geometry.rig == "spot" and config.geometry.views == ("front", "left", "right", "back")
    front = config.geometry.camera("front")
    assert (front.yaw_deg, front.pitch_deg, front.hfov_deg) == (0.0, 0.0, 120.0)  # the stitcher's virtual camera
    result = json.loads(out.with_suffix(".json").read_text())
    assert result["settings"]["rig"] == "spot" and result["history"][0]["samples"] > 100


def test_rig_is_a_flag_of_the_recipes_only(tmp_path, capsys):
    assert main([str(tmp_path), "--rig", "spot", "-o", str(tmp_path / "s.pt")]) == 2
    assert "--rig chooses the cameras a recipe renders" in capsys.readouterr().err
