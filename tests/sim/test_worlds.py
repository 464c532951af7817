import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.scene import SceneRenderer
from sim.world import WORLD_NAMES, load_world
from configs.errors import UserError


def test_the_training_grid_has_the_thesis_715_starts_and_the_test_grid_98():
    world = load_world("map1")
    goal = (0.3, 0.0, 0.0)
    assert len(world.starts(goal, "train")) == 715
    test = world.starts(goal, "test")
    assert len(test) == 98
    assert {s.radius_m for s in test} == {0.5, 1.0}


def test_starts_lie_at_radius_r_and_heading_o_from_the_goal():
    world = load_world("map2")
    goal = (0.3, 0.0, 0.0)
    for start in world.starts(goal, "test"):
        x, y, yaw = start.pose
        assert math.hypot(x - goal[0], y - goal[1]) == pytest.approx(start.radius_m)
        assert math.degrees(math.atan2(math.sin(yaw), math.cos(yaw))) == pytest.approx(
            (start.heading_deg + 180) % 360 - 180)
    straight_back = next(s for s in world.starts(goal, "test") if s.approach_deg == 0)
    assert straight_back.pose[0] < goal[0]  # A = 0: further out from the chair's seat


@pytest.mark.parametrize("name", WORLD_NAMES)
def test_every_world_sees_its_target_from_the_goal_pose(name):
    world = load_world(name)
    placed = {world.target_body: world.target_pose} if world.target_pose else None
    renderer = SceneRenderer(world.scene, (96, 96), body_poses=placed, target_body=world.target_body)
    try:
        target = renderer.body_pose(world.target_body)
        goal = world.goal_pose(target)
        assert math.hypot(goal[0] - target[0], goal[1] - target[1]) == pytest.approx(world.goal_distance_m)
        mask = renderer.target_mask("front", *goal)
        assert mask.mean() > 0.05  # the target fills a good part of the goal front view
        ys, xs = np.nonzero(mask)
        assert abs(xs.mean() - 48) < 10  # centred: the goal pose faces the target
        assert not renderer.target_mask("back", *goal).any()
    finally:
        renderer.close()


def test_map3_moves_the_chair_and_map5_changes_it():
    base = load_world("map1")
    moved = load_world("map3")
    assert moved.scene == base.scene and moved.target_pose == (-0.6, 2.0, -1.0)
    assert load_world("map5").prompt == "blue chair" and load_world("map5").scene != base.scene
    assert load_world("map4").scene.name == "office.xml"


def test_an_unknown_world_is_named(tmp_path):
    with pytest.raises(UserError, match="map1"):
        load_world("map9")


def test_the_several_chair_worlds_are_held_out_and_name_chairs_their_scenes_have():
    from sim.scene import body_poses
    from sim.world import EVALUATION_WORLDS

    for name in ("two-chairs", "three-chairs", "near-twin"):
        world = load_world(name)
        assert name in EVALUATION_WORLDS and world.others
        poses = body_poses(world.scene, world.others)
        target = body_poses(world.scene, (world.target_body,))[world.target_body]
        assert all(math.hypot(x - target[0], y - target[1]) > 1.0 for x, y, _ in poses.values())


def test_an_episode_ending_in_front_of_another_chair_is_named_and_one_at_the_goal_is_not():
    from sim.world import ended_at_other

    other = {"chair2": (3.0, 0.0, math.pi)}
    goal = (0.0, 0.0, math.pi)
    assert ended_at_other((1.8, 0.0, 0.0), other, goal) == "chair2"  # 1.2 m in front of it, facing it
    assert ended_at_other((1.8, 0.0, math.pi), other, goal) is None  # there, but facing away
    assert ended_at_other((0.2, 0.0, 0.0), other, goal) is None  # at the goal: the neighbour does not count


def test_a_randomised_world_by_seed_is_the_procedural_world_its_mock_and_evaluation_see():
    from sim.procedural import RandomWorld
    from sim.world import HELD_OUT_RANDOM_SEED, evaluation_world_like, other_poses

    world = load_world(f"random:{HELD_OUT_RANDOM_SEED + 3}")
    drawn = RandomWorld.sample(HELD_OUT_RANDOM_SEED + 3)
    assert world.seed == HELD_OUT_RANDOM_SEED + 3 and world.spec == f"random:{HELD_OUT_RANDOM_SEED + 3}"
    assert world.target_pose == drawn.target_pose and world.goal_pose(world.target_pose) == pytest.approx(drawn.goal_pose)
    assert world.others == tuple(drawn.others) and other_poses(world) == {n: drawn.bodies[n] for n in drawn.others}
    assert len(world.starts(drawn.goal_pose)) == 98 and evaluation_world_like(world, "test") is None
    assert world.name == f"random world {HELD_OUT_RANDOM_SEED + 3}"  # what lm-label's stand-in teacher reads back


@pytest.mark.parametrize("name", ["random:", "random:-4", "random:4e6", "random:1234567890123"])
def test_a_randomised_world_needs_a_whole_seed(name):
    with pytest.raises(UserError, match="random:<seed>"):
        load_world(name)


def test_the_mock_renders_a_randomised_world_as_the_recipes_do():
    """The mock's renderer of ``random:<seed>`` shows what the recipes' procedural renderer shows."""
    from sim.procedural import RandomWorld, procedural_renderer

    world = load_world("random:4000001")
    mock = SceneRenderer(world.scene, (48, 64), body_poses=None, target_body=world.target_body, others=world.others)
    RandomWorld.sample(4000001).apply(mock)
    recipe = procedural_renderer((48, 64))
    RandomWorld.sample(4000001).apply(recipe)
    goal = world.goal_pose(world.target_pose)
    assert np.array_equal(mock.render(*goal)["front"], recipe.render(*goal)["front"])
    assert mock.target_mask("front", *goal).any()


@given(st.text(max_size=16))
@settings(max_examples=80, deadline=None)
def test_any_randomised_world_name_loads_or_is_refused_in_one_line(tail):
    """``--world random:<anything>`` (lm-eval's sweep form too): a world, or a UserError, nothing else."""
    from sim.eval_cli import eval_worlds

    for name in (f"random:{tail}", f"random:{tail}+{tail}", f"random:4000000+{tail}"):
        try:
            worlds = eval_worlds(name, 3)
        except UserError as exc:
            assert "\n" not in str(exc) and "random:" in str(exc)
        else:
            assert 1 <= len(worlds) <= 3 and all(w.seed is not None for w in worlds)
