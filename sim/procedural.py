"""Randomised training worlds: one room, re-made per seed, for the object-centric recipe.

``RandomWorld.sample(seed)`` draws a room (size, wall, floor and light colours), a chair of the
procedural family (seat size and height, back height and width, four legs or a pedestal, arms or
none, colour), the chair's position and yaw over the free floor, and up to six distractors, and
checks that the chair, its goal pose and the ring of starts in front of it stand clear of the walls
and of every distractor. Up to two other chairs (another colour, the target's shape or another's;
beside the target, behind the goal, or anywhere off the starts) come from a third stream: every chair is a chair
to the segmenter, and the head's rollouts follow the goal's one among them. Hard negatives for the segmenter come from a second random stream (so
the rest of each seed's world is unchanged): a potted plant, a shelf, boards on the walls, and
now and then a distractor in the chair's own colour. ``apply(renderer)`` writes it into ``sim/scenes/procedural.xml``'s model
without recompiling, so one renderer serves every seed. The same seed gives the same world.

These worlds are for collection and for selecting checkpoints on held-out seeds; the evaluation
worlds (MAPs 2-5) have their own scenes and are never drawn from here.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from sim.scene import HIDDEN_GROUP
from sim.poses import Start, goal_in_front

#: Distance (m) of the goal pose in front of the chair's seat, as in the evaluation worlds.
GOAL_DISTANCE_M = 1.2
#: Starts are drawn up to this far (m) from the goal; the free-floor check covers them.
START_RADIUS_M = 1.4
#: Clearance (m) kept between walls or distractors and the chair, its goal and its starts.
CLEARANCE_M = 0.35
DISTRACTORS = 6
#: The hard negatives drawn after the distractors: a potted plant, a shelf, boards on the walls.
PLANT, SHELF, BOARDS = 6, 7, 3
#: Footprint radius (m) of each floor distractor, for the clearance checks.
DISTRACTOR_RADII_M = (0.75, 0.75, 0.4, 0.4, 0.4, 0.4, 0.4, 0.85)
#: Other chairs (bodies ``other_chair1``..), each placed with its probability.
OTHER_CHAIRS, OTHER_CHAIR_P = 2, (0.6, 0.3)
OTHER_CHAIR_BODIES = tuple(f"other_chair{i}" for i in range(1, OTHER_CHAIRS + 1))
CHAIR_GEOMS = ("seat", "back", "leg1", "leg2", "leg3", "leg4", "pedestal", "foot", "arm1", "arm2")


def scene_path() -> Path:
    return Path(str(resources.files("sim") / "scenes" / "procedural.xml"))


_RENDERERS: dict = {}


def procedural_renderer(image_size: tuple[int, int]):
    """This process's renderer of the procedural scene at ``image_size`` (building the GL context is
    the slow part, so collection and rollouts keep one per process and re-make the world in it)."""
    key = tuple(image_size)
    if key not in _RENDERERS:
        from sim.scene import SceneRenderer

        _RENDERERS[key] = SceneRenderer(scene_path(), key, others=OTHER_CHAIR_BODIES)
    return _RENDERERS[key]


def _colour(rng: np.random.Generator, saturation: tuple[float, float], value: tuple[float, float]) -> list[float]:
    r, g, b = colorsys.hsv_to_rgb(rng.random(), rng.uniform(*saturation), rng.uniform(*value))
    return [r, g, b, 1.0]


def _green(rng: np.random.Generator) -> list[float]:
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(0.2, 0.45), rng.uniform(0.35, 0.9), rng.uniform(0.2, 0.7))
    return [r, g, b, 1.0]


@dataclass
class RandomWorld:
    """One randomised world: everything ``apply`` writes, and the poses the expert needs."""

    seed: int
    room: tuple[float, float]
    target_pose: tuple[float, float, float]
    geoms: dict[str, dict] = field(default_factory=dict)  # name -> {pos, size, rgba, hidden}
    bodies: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # name -> (x, y, yaw)
    floor_rgba: list[float] = field(default_factory=list)
    lights: list[tuple[list[float], list[float]]] = field(default_factory=list)  # (pos, diffuse)
    headlight: tuple[float, float] = (0.45, 0.5)
    others: list[str] = field(default_factory=list)  # the other chairs' bodies this seed places

    @property
    def on_pedestal(self) -> bool:
        """Whether the target chair stands on a pedestal (the family's other kind: four legs)."""
        return not self.geoms["pedestal"].get("hidden")

    @property
    def goal_pose(self) -> tuple[float, float, float]:
        return goal_in_front(self.target_pose, GOAL_DISTANCE_M)

    def inside(self, x: float, y: float, margin: float) -> bool:
        return abs(x) <= self.room[0] - margin and abs(y) <= self.room[1] - margin

    @classmethod
    def sample(cls, seed: int) -> "RandomWorld":
        rng = np.random.default_rng([7001, seed])
        room = (float(rng.uniform(2.8, 4.5)), float(rng.uniform(2.8, 4.5)))
        world = cls(seed, room, (0.0, 0.0, 0.0))
        world._sample_chair(rng)
        for _ in range(200):
            pose = (float(rng.uniform(-room[0], room[0])), float(rng.uniform(-room[1], room[1])),
                    float(rng.uniform(-math.pi, math.pi)))
            world.target_pose = pose
            if world._chair_clear():
                break
        else:  # a small room: the centre, facing along its longer side, always fits
            world.target_pose = (-(GOAL_DISTANCE_M + START_RADIUS_M) / 2, 0.0, 0.0) if room[0] >= room[1] else (0.0, -1.3, math.pi / 2)
        world.bodies["target"] = world.target_pose
        world._sample_room(rng)
        world._sample_distractors(rng)
        # Second and third streams, so that the chair, room and distractors of every seed stay as they were.
        world._sample_clutter(np.random.default_rng([7002, seed]))
        world._sample_other_chairs(np.random.default_rng([7003, seed]))
        return world

    def _chair_clear(self) -> bool:
        x, y, yaw = self.target_pose
        if not self.inside(x, y, 0.45 + CLEARANCE_M):
            return False
        gx, gy, _ = self.goal_pose
        for angle in np.linspace(-math.pi / 2, math.pi / 2, 9):
            px, py = gx + START_RADIUS_M * math.cos(yaw + angle), gy + START_RADIUS_M * math.sin(yaw + angle)
            if not self.inside(px, py, CLEARANCE_M + 0.45):  # the robot's half-length
                return False
        return self.inside(gx, gy, CLEARANCE_M + 0.45)

    def blocked(self, x: float, y: float, radius: float) -> bool:
        """Whether a footprint of ``radius`` at (x, y) would stand on the chair, its goal or its starts."""
        tx, ty, _ = self.target_pose
        gx, gy, _ = self.goal_pose
        return (math.hypot(x - tx, y - ty) < radius + 0.45 + CLEARANCE_M
                or math.hypot(x - gx, y - gy) < radius + START_RADIUS_M + 0.45 + CLEARANCE_M)

    def _sample_chair(self, rng: np.random.Generator, prefix: str = "", colour: list[float] | None = None) -> None:
        """A chair of the family: the target's geoms, or (``prefix``) another chair's in ``colour``."""
        sx, sy = float(rng.uniform(0.17, 0.28)), float(rng.uniform(0.17, 0.28))
        seat_h, seat_t = float(rng.uniform(0.38, 0.52)), float(rng.uniform(0.02, 0.05))
        back_h, back_t = float(rng.uniform(0.15, 0.42)), float(rng.uniform(0.02, 0.05))
        back_w = sy * float(rng.uniform(0.7, 1.0))
        drawn = _colour(rng, (0.35, 1.0), (0.3, 0.95))
        colour = colour or drawn
        back_colour = colour if rng.random() < 0.8 else _colour(rng, (0.35, 1.0), (0.3, 0.95))
        if prefix:  # another chair's back keeps off the target's colour too
            back_colour = colour
        frame = _colour(rng, (0.0, 0.3), (0.05, 0.7))
        top = seat_h + seat_t
        geoms = {}
        geoms["seat"] = {"pos": [0, 0, seat_h], "size": [sx, sy, seat_t], "rgba": colour}
        geoms["back"] = {"pos": [-sx + back_t, 0, top + back_h], "size": [back_t, back_w, back_h], "rgba": back_colour}
        pedestal = rng.random() < 0.35
        radius = float(rng.uniform(0.012, 0.03))
        inset = float(rng.uniform(0.0, 0.04))
        for i, (ix, iy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1)), 1):
            geoms[f"leg{i}"] = {"pos": [ix * (sx - radius - inset), iy * (sy - radius - inset), seat_h / 2],
                                "size": [radius, seat_h / 2], "rgba": frame, "hidden": pedestal}
        geoms["pedestal"] = {"pos": [0, 0, seat_h / 2], "size": [float(rng.uniform(0.025, 0.05)), seat_h / 2],
                             "rgba": frame, "hidden": not pedestal}
        geoms["foot"] = {"pos": [0, 0, 0.02], "size": [float(rng.uniform(0.18, 0.3)), 0.02], "rgba": frame,
                         "hidden": not pedestal}
        arms = rng.random() < 0.3
        arm_h = top + float(rng.uniform(0.12, 0.22))
        for i, side in ((1, 1), (2, -1)):
            geoms[f"arm{i}"] = {"pos": [0, side * (sy - 0.02), arm_h], "size": [sx * 0.8, 0.02, 0.02],
                                "rgba": back_colour, "hidden": not arms}
        self.geoms.update({prefix + name: values for name, values in geoms.items()})

    def _sample_other_chairs(self, rng: np.random.Generator) -> None:
        """Chairs that are not the target: another colour (a hue a quarter-turn or more away, or a
        grey), the target's own shape in half of them (a near twin), placed beside the target, behind
        the goal (in its back view, past the starts) or anywhere, never on the target, the goal, the
        ring of starts or another object."""
        target_hue = colorsys.rgb_to_hsv(*self.geoms["seat"]["rgba"][:3])[0]
        placed: list[tuple[float, float]] = []
        for i in range(1, OTHER_CHAIRS + 1):
            prefix, body = f"o{i}_", f"other_chair{i}"
            present = rng.random() < OTHER_CHAIR_P[i - 1]
            if rng.random() < 0.25:
                colour = _colour(rng, (0.0, 0.12), (0.1, 0.9))
            else:
                hue = (target_hue + rng.uniform(0.25, 0.75)) % 1.0
                r, g, b = colorsys.hsv_to_rgb(hue, rng.uniform(0.35, 1.0), rng.uniform(0.3, 0.95))
                colour = [r, g, b, 1.0]
            twin = rng.random() < 0.5
            if twin:
                for name in CHAIR_GEOMS:
                    self.geoms[prefix + name] = {**self.geoms[name], "rgba": list(self.geoms[name]["rgba"])}
                for name in ("seat", "back", "arm1", "arm2"):
                    self.geoms[prefix + name]["rgba"] = colour
            else:
                self._sample_chair(rng, prefix, colour)
            pose = self._place_other_chair(rng, placed) if present else None
            self.bodies[body] = pose or (0.0, 0.0, 0.0)
            if pose is None:
                for name in CHAIR_GEOMS:
                    self.geoms[prefix + name]["hidden"] = True
            else:
                placed.append(pose[:2])
                self.others.append(body)

    def _place_other_chair(self, rng: np.random.Generator, placed: list[tuple[float, float]]) -> tuple[float, float, float] | None:
        tx, ty, tyaw = self.target_pose
        gx, gy, _ = self.goal_pose
        # From the chair on through the goal: the starts lie this way, and so does the goal's back view.
        away = (math.cos(tyaw), math.sin(tyaw))
        where = rng.random()
        for _ in range(60):
            if where < 0.4:  # beside the target
                distance, bearing = rng.uniform(0.9, 1.8), tyaw + rng.choice([-1, 1]) * rng.uniform(math.pi / 4, 3 * math.pi / 4)
                x, y = tx + distance * math.cos(bearing), ty + distance * math.sin(bearing)
            elif where < 0.7:  # behind the goal (its back view), past the ring of starts
                distance, bearing = rng.uniform(2.3, 3.6), math.atan2(away[1], away[0]) + rng.uniform(-0.6, 0.6)
                x, y = gx + distance * math.cos(bearing), gy + distance * math.sin(bearing)
            else:
                x, y = rng.uniform(-self.room[0], self.room[0]), rng.uniform(-self.room[1], self.room[1])
            x, y = float(x), float(y)
            dx, dy = x - gx, y - gy
            on_starts = math.hypot(dx, dy) < START_RADIUS_M + 0.8 and dx * away[0] + dy * away[1] > -0.8
            if (self.inside(x, y, 0.45) and not on_starts and math.hypot(x - tx, y - ty) >= 0.85
                    and all(math.hypot(x - px, y - py) >= 0.9 for px, py in placed)
                    and not self._on_distractor(x, y)):
                return (x, y, float(rng.uniform(-math.pi, math.pi)))
        return None

    def _distractor_geoms(self, i: int) -> list[str]:
        """The geoms of floor distractor ``i`` (``d{i}``, or its parts ``d{i}_top``...)."""
        return [n for n in self.geoms if n == f"d{i}" or n.startswith(f"d{i}_")]

    def _distractor_shown(self, i: int) -> bool:
        return any(not self.geoms[n].get("hidden") for n in self._distractor_geoms(i))

    def _on_distractor(self, x: float, y: float) -> bool:
        for i in range(SHELF + 1):
            name = f"distractor{i}"
            if self._distractor_shown(i) and name in self.bodies:
                bx, by, _ = self.bodies[name]
                if math.hypot(x - bx, y - by) < DISTRACTOR_RADII_M[i] + 0.35:
                    return True
        return False

    def _sample_room(self, rng: np.random.Generator) -> None:
        hx, hy = self.room
        height = float(rng.uniform(1.0, 1.5))
        walls = {"wall_n": ([hx, 0, height], [0.05, hy, height]), "wall_s": ([-hx, 0, height], [0.05, hy, height]),
                 "wall_e": ([0, -hy, height], [hx, 0.05, height]), "wall_w": ([0, hy, height], [hx, 0.05, height])}
        for name, (pos, size) in walls.items():
            self.geoms[name] = {"pos": pos, "size": size, "rgba": _colour(rng, (0.0, 0.45), (0.45, 0.95))}
        self.floor_rgba = _colour(rng, (0.0, 0.5), (0.12, 0.85))  # down to a dark carpet
        self.lights = [([float(rng.uniform(-hx, hx)), float(rng.uniform(-hy, hy)), 3.0], [float(rng.uniform(0.2, 0.7))] * 3)
                       for _ in range(2)]
        self.headlight = (float(rng.uniform(0.25, 0.6)), float(rng.uniform(0.3, 0.6)))

    def _sample_distractors(self, rng: np.random.Generator) -> None:
        for i in range(DISTRACTORS):
            names = [n for n in (f"d{i}", f"d{i}_top", f"d{i}_base")]
            colour = _colour(rng, (0.0, 1.0), (0.2, 0.95))
            placed = self._place(rng, DISTRACTOR_RADII_M[i]) if rng.random() < 0.8 else None
            self.bodies[f"distractor{i}"] = placed or (0.0, 0.0, 0.0)
            for name in names:
                self.geoms[name] = {"rgba": colour, "hidden": placed is None}

    def _place(self, rng: np.random.Generator, radius: float) -> tuple[float, float, float] | None:
        for _ in range(50):
            x, y = float(rng.uniform(-self.room[0], self.room[0])), float(rng.uniform(-self.room[1], self.room[1]))
            if self.inside(x, y, radius) and not self.blocked(x, y, radius):
                return (x, y, float(rng.uniform(-math.pi, math.pi)))
        return None

    def _sample_clutter(self, rng: np.random.Generator) -> None:
        """Hard negatives for the segmenter: things a lab has that a chair-finder confuses with a
        chair (a plant, a shelf, a wall cut by a board, a box in the chair's own colour)."""
        plant = self._place(rng, DISTRACTOR_RADII_M[PLANT]) if rng.random() < 0.6 else None
        self.bodies[f"distractor{PLANT}"] = plant or (0.0, 0.0, 0.0)
        pot_r, pot_h = float(rng.uniform(0.1, 0.2)), float(rng.uniform(0.12, 0.25))
        leaf_r, leaf_h = float(rng.uniform(0.18, 0.35)), float(rng.uniform(0.25, 0.55))
        self.geoms[f"d{PLANT}_base"] = {"pos": [0, 0, pot_h], "size": [pot_r, pot_h],
                                        "rgba": _colour(rng, (0.0, 0.6), (0.2, 0.8)), "hidden": plant is None}
        self.geoms[f"d{PLANT}_top"] = {"pos": [0, 0, 2 * pot_h + leaf_h * 0.8], "size": [leaf_r, leaf_r, leaf_h],
                                       "rgba": _green(rng), "hidden": plant is None}
        shelf = self._place(rng, DISTRACTOR_RADII_M[SHELF]) if rng.random() < 0.6 else None
        self.bodies[f"distractor{SHELF}"] = shelf or (0.0, 0.0, 0.0)
        half = [float(rng.uniform(0.15, 0.3)), float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.4, 1.0))]
        self.geoms[f"d{SHELF}"] = {"pos": [0, 0, half[2]], "size": half, "rgba": _colour(rng, (0.0, 0.8), (0.2, 0.9)),
                                   "hidden": shelf is None}
        hx, hy = self.room
        wall_top = 2 * self.geoms["wall_n"]["size"][2]
        for i in range(BOARDS):
            wall = int(rng.integers(4))
            along, half_w = (hy, hx)[wall // 2], float(rng.uniform(0.2, 1.0))
            centre = float(rng.uniform(-along + half_w, along - half_w)) if along > half_w else 0.0
            half_h = float(rng.uniform(0.12, 0.6))
            z = float(rng.uniform(max(0.35, half_h + 0.1), min(1.9, wall_top - half_h)))
            inner = (hx, -hx, -hy, hy)[wall] - (0.06, -0.06, -0.06, 0.06)[wall]
            pos, size = ([inner, centre, z], [0.01, half_w, half_h]) if wall < 2 else ([centre, inner, z], [half_w, 0.01, half_h])
            white = rng.random() < 0.5
            rgba = [*(float(rng.uniform(0.85, 1.0)),) * 3, 1.0] if white else _colour(rng, (0.0, 1.0), (0.15, 0.95))
            self.geoms[f"board{i}"] = {"pos": pos, "size": size, "rgba": rgba, "hidden": rng.random() < 0.35}
        # Shape, not colour: now and then one floor distractor takes the chair's colour.
        if rng.random() < 0.5:
            seen = [i for i in range(SHELF + 1) if self._distractor_shown(i)]
            if seen:
                i = int(rng.choice(seen))
                jitter = np.clip(np.asarray(self.geoms["seat"]["rgba"][:3]) + rng.normal(0, 0.04, 3), 0, 1)
                for name in self._distractor_geoms(i):
                    self.geoms[name]["rgba"] = [*map(float, jitter), 1.0]

    def apply(self, renderer) -> None:
        """Write this world into the renderer's model (``sim/scenes/procedural.xml``)."""
        mujoco, model = renderer._mujoco, renderer.model
        for name, values in self.geoms.items():
            geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
            if geom < 0:
                continue
            if "pos" in values:
                model.geom_pos[geom] = values["pos"]
            if "size" in values:
                size = list(values["size"]) + [0.0] * (3 - len(values["size"]))
                model.geom_size[geom] = size
                model.geom_rbound[geom] = float(np.linalg.norm(size))
            model.geom_rgba[geom] = values["rgba"]
            model.geom_group[geom] = HIDDEN_GROUP if values.get("hidden") else 0
        for name, (x, y, yaw) in self.bodies.items():
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            model.body_pos[body] = (x, y, 0.0)
            model.body_quat[body] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "floor")
        model.mat_rgba[floor] = self.floor_rgba
        for i, (pos, diffuse) in enumerate(self.lights):
            model.light_pos[i] = pos
            model.light_diffuse[i] = diffuse
        model.vis.headlight.ambient[:] = [self.headlight[0]] * 3
        model.vis.headlight.diffuse[:] = [self.headlight[1]] * 3
        mujoco.mj_kinematics(model, renderer.data)


def random_start(goal: tuple[float, float, float], rng: np.random.Generator, max_radius_m: float = START_RADIUS_M) -> Start:
    """A start around ``goal`` in the thesis' parametrisation, drawn instead of taken from a grid:
    radius up to ``max_radius_m`` (uniform over the area), approach angle within 90 degrees of the
    target's front, any heading."""
    gx, gy, gyaw = goal
    radius = max_radius_m * math.sqrt(rng.uniform(0.005, 1.0))
    approach, heading = float(rng.uniform(-90, 90)), float(rng.uniform(-180, 180))
    angle = gyaw + math.pi + math.radians(approach)
    yaw = gyaw + math.radians(heading)
    pose = (gx + radius * math.cos(angle), gy + radius * math.sin(angle), math.atan2(math.sin(yaw), math.cos(yaw)))
    return Start(round(radius, 3), round(approach, 1), round(heading, 1), pose)
