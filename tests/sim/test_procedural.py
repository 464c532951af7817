"""Randomised training worlds: the same seed makes the same world, and the chair stands clear."""

import math

import numpy as np

from sim.procedural import CLEARANCE_M, GOAL_DISTANCE_M, RandomWorld


def test_the_same_seed_makes_the_same_world_and_another_seed_another():
    a, b, c = RandomWorld.sample(11), RandomWorld.sample(11), RandomWorld.sample(12)
    assert a == b
    assert a.target_pose != c.target_pose and a.geoms["seat"] != c.geoms["seat"]


def test_the_chair_its_goal_and_its_starts_stand_clear_of_walls_and_distractors():
    for seed in range(40):
        world = RandomWorld.sample(seed)
        x, y, yaw = world.target_pose
        assert world.inside(x, y, 0.45 + CLEARANCE_M), seed
        gx, gy, gyaw = world.goal_pose
        assert abs(math.hypot(gx - x, gy - y) - GOAL_DISTANCE_M) < 1e-9
        assert world.inside(gx, gy, 0.45 + CLEARANCE_M), seed
        for index in range(6):
            name = f"distractor{index}"
            hidden = all(world.geoms[g].get("hidden") for g in world.geoms if g.startswith(f"d{index}"))
            if hidden:
                continue
            dx, dy, _ = world.bodies[name]
            radius = 0.75 if index < 2 else 0.4
            assert not world.blocked(dx, dy, radius), (seed, name)
            assert world.inside(dx, dy, radius), (seed, name)


def test_the_chair_family_varies_its_base_and_arms():
    worlds = [RandomWorld.sample(seed) for seed in range(30)]
    pedestals = {w.geoms["pedestal"]["hidden"] for w in worlds}
    arms = {w.geoms["arm1"]["hidden"] for w in worlds}
    assert pedestals == {True, False} and arms == {True, False}


def test_a_world_renders_with_its_chair_in_the_goal_front_view():
    from sim.procedural import scene_path
    from sim.scene import SceneRenderer

    renderer = SceneRenderer(scene_path(), (64, 64))
    try:
        for seed in (3, 4):
            world = RandomWorld.sample(seed)
            world.apply(renderer)
            assert np.allclose(renderer.body_pose("target"), world.target_pose)
            front = renderer.target_mask("front", *world.goal_pose)
            assert front.sum() > 20
            cols = np.flatnonzero(front.any(0))
            assert abs((cols[0] + cols[-1]) / 2 - 32) < 8  # the goal faces the chair
    finally:
        renderer.close()
