"""Randomised training worlds: the same seed makes the same world, and the chair stands clear."""

import math

import numpy as np

from runtime.geometry import wrap_angle
from sim.procedural import CLEARANCE_M, DISTRACTOR_RADII_M, GOAL_DISTANCE_M, RandomWorld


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
        for index, radius in enumerate(DISTRACTOR_RADII_M):
            name = f"distractor{index}"
            hidden = all(world.geoms[g].get("hidden") for g in world.geoms if g == f"d{index}" or g.startswith(f"d{index}_"))
            if hidden:
                continue
            dx, dy, _ = world.bodies[name]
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


def test_hard_negatives_vary_from_room_to_room():
    worlds = [RandomWorld.sample(seed) for seed in range(40)]
    assert {w.geoms["d6_top"]["hidden"] for w in worlds} == {True, False}  # a plant in some rooms
    assert {w.geoms["d7"]["hidden"] for w in worlds} == {True, False}  # a shelf in some
    assert any(not w.geoms["board0"]["hidden"] for w in worlds)
    chair_coloured = sum(any(g["rgba"][:3] != w.geoms["seat"]["rgba"][:3] and np.allclose(g["rgba"][:3], w.geoms["seat"]["rgba"][:3], atol=0.2)
                             for n, g in w.geoms.items() if n.startswith("d") and not g.get("hidden")) for w in worlds)
    assert chair_coloured >= 5  # shape, not colour, tells the chair
    for w in worlds:  # boards hang on the walls, inside the room and below the walls' top
        for i in range(3):
            (x, y, z), (sx, sy, sz) = w.geoms[f"board{i}"]["pos"], w.geoms[f"board{i}"]["size"]
            assert abs(x) + sx <= w.room[0] + 1e-9 and abs(y) + sy <= w.room[1] + 1e-9
            assert z - sz > 0 and z + sz <= 2 * w.geoms["wall_n"]["size"][2] + 1e-9


def _hue_apart(a, b) -> float:
    import colorsys

    ha, hb = colorsys.rgb_to_hsv(*a[:3])[0], colorsys.rgb_to_hsv(*b[:3])[0]
    return min(abs(ha - hb), 1 - abs(ha - hb))


def test_other_chairs_stand_in_the_room_off_the_target_in_another_colour():
    worlds = [RandomWorld.sample(seed) for seed in range(80)]
    assert {len(w.others) for w in worlds} == {0, 1, 2}
    twins = 0
    for w in worlds:
        tx, ty, _ = w.target_pose
        for body in w.others:
            prefix = f"o{body[-1]}_"
            x, y, _ = w.bodies[body]
            assert math.hypot(x - tx, y - ty) >= 0.85 and w.inside(x, y, 0.45), (w.seed, body)
            seat, target_seat = w.geoms[prefix + "seat"]["rgba"], w.geoms["seat"]["rgba"]
            grey = max(seat[:3]) - min(seat[:3]) <= 0.12 * max(seat[:3]) + 1e-9
            assert grey or _hue_apart(seat, target_seat) >= 0.25 - 1e-9, (w.seed, body)
            assert not w.geoms[prefix + "seat"].get("hidden")
            twins += w.geoms[prefix + "seat"]["size"] == w.geoms["seat"]["size"]
        for i in (1, 2):
            if f"other_chair{i}" not in w.others:
                assert all(g.get("hidden") for n, g in w.geoms.items() if n.startswith(f"o{i}_"))
    assert twins >= 5  # some are the target's own shape in another colour


def test_other_chairs_keep_off_the_ring_of_starts_and_some_stand_in_the_goals_back_view():
    from sim.procedural import START_RADIUS_M

    chairs = in_back_view = 0
    for seed in range(400):
        w = RandomWorld.sample(seed)
        _, _, yaw = w.target_pose
        gx, gy, goal_yaw = w.goal_pose
        for body in w.others:
            x, y, _ = w.bodies[body]
            dx, dy = x - gx, y - gy
            away = dx * math.cos(yaw) + dy * math.sin(yaw)  # the goal is in front of the chair: starts lie further on
            assert math.hypot(dx, dy) >= START_RADIUS_M + 0.45 or away <= 0, (seed, body)
            chairs += 1
            in_back_view += abs(wrap_angle(math.atan2(dy, dx) - goal_yaw)) > math.radians(135)
    assert in_back_view > 0.25 * chairs  # the sign mended: 12% of them before, by other placements


def test_the_category_mask_holds_every_chair_and_the_target_mask_the_target_alone():
    from sim.procedural import procedural_renderer

    renderer = procedural_renderer((64, 64))
    world = next(w for w in map(RandomWorld.sample, range(100)) if w.others)
    world.apply(renderer)
    other = renderer.body_pose(world.others[0])
    # stand 1.5 m from the other chair, facing it
    bearing = math.atan2(world.target_pose[1] - other[1], world.target_pose[0] - other[0])
    pose = (other[0] + 1.5 * math.cos(bearing), other[1] + 1.5 * math.sin(bearing), bearing + math.pi)
    target, every = renderer.target_mask("front", *pose), renderer.target_mask("front", *pose, category=True)
    assert every.sum() > target.sum() + 20 and not (target & ~every).any()
