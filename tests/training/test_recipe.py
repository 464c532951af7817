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


def test_where_another_chair_is_in_the_goal_views_the_heads_goal_features_are_the_goal_chairs_alone():
    """The rollouts see every chair's masks (as from a category segmenter); the tracker keeps the
    goal's chair, so the features the head learns from are the target's, not the pair's."""
    import numpy as np

    from runtime.geometry import geometry_features
    from runtime.target_track import TargetTracker
    from sim.procedural import RandomWorld, procedural_renderer
    from sim.settings import load_sim_config
    from training import recipe
    from training.settings import RecipeConfig

    settings = RecipeConfig(image_size=(64, 64), workers=1, noise_share=0.0, max_steps=3)
    spec, sim_config = recipe.recipe_spec(settings), load_sim_config()
    recipe._init_worker(sim_config, settings, spec, None)
    renderer = procedural_renderer((64, 64))

    def goal_masks(world, category):
        return {v: m if m.any() else None for v, m in
                ((v, renderer.target_mask(v, *world.goal_pose, category=category)) for v in spec.views)}

    def pixels(masks, view):
        return 0 if masks[view] is None else int(masks[view].sum())

    for seed in range(300):  # a world whose goal views show another chair well apart from the target
        world = RandomWorld.sample(seed)
        world.apply(renderer)
        every, target = goal_masks(world, True), goal_masks(world, False)
        seen = sum(pixels(target, v) for v in spec.views)
        apart = [v for v in spec.views if pixels(target, v) == 0 and pixels(every, v) >= 0.6 * seen > 0]
        if apart and all(pixels(every, v) == pixels(target, v) for v in spec.views if v not in apart):
            break
    else:
        raise AssertionError("no world of 300 shows another chair apart from the target in its goal views")
    goal = recipe.run_episode(("random", seed, 0, "expert"))["goal"][0]
    alone = geometry_features(TargetTracker(spec, sim_config.tracking).select(target), spec)
    pair = geometry_features(TargetTracker(spec, sim_config.tracking).select(every), spec)  # no identity: both kept
    assert not np.allclose(alone, pair)
    assert np.allclose(goal, alone, atol=1e-5)
