"""Evaluation worlds: a scene, its target object, the goal pose, and the thesis' start grids.

A world is a YAML file (``sim/worlds/map1.yaml`` ... ``map5.yaml``, and the several-chair worlds
``two-chairs``, ``three-chairs`` and ``near-twin``) that names a
MuJoCo scene, the target body and the prompt, where the target stands, and how far in front of
it the goal pose is. Copy one and edit it to make a new world.

Start poses follow the thesis' parametrisation around the goal pose: radius R (m) from the goal
position, approach angle A (deg) from the target's front direction (0 = straight out from the
seat, +-90 = to its sides), and heading O (deg) relative to the goal heading.

``random:<seed>`` names a randomised world instead (``sim/procedural.py``: a room, a chair and its
clutter drawn from the seed, the test grid around its goal). Seeds in ``HELD_OUT_RANDOM_SEEDS``
(4,000,000-4,999,999) are used by no recipe, for training or selection, and never collected on:
closed-loop checks of the whole chain on worlds like the training ones that no part has seen.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass
from typing import Annotated
from importlib import resources
from pathlib import Path

from configs.errors import UserError
from configs.loader import build_dataclass, read_yaml
from configs.schema import In, checked
from runtime.geometry import wrap_deg
from sim.poses import Start, goal_in_front  # noqa: F401 (where the worlds' users have always found them)

TRAIN_GRID = {"R": (0.3, 0.45, 0.6, 0.9, 1.2), "A": tuple(range(-90, 91, 15)), "O": tuple(range(-150, 151, 30))}
TEST_GRID = {"R": (0.5, 1.0), "A": (-80, -50, -25, 0, 25, 50, 80), "O": (-135, -90, -45, 0, 45, 90, 135)}
WORLD_NAMES = ("map1", "map2", "map3", "map4", "map5", "map5-same-room", "two-chairs", "three-chairs", "near-twin")
#: Worlds held out for evaluation: never collected on, measured for statistics or selected on.
EVALUATION_WORLDS = WORLD_NAMES[1:]
#: ``random:<seed>``: a randomised world (sim/procedural.py) made from its seed; its name (in
#: reports and in recordings' metadata, which lm-label's stand-in teacher reads back) is
#: ``random world <seed>``.
RANDOM_PREFIX = "random:"
RANDOM_WORLD_NAME = "random world "
#: Randomised worlds of these seeds are no recipe's and nobody collects on them (lm-collect refuses):
#: lm-eval's held-out sweeps. The recipes train below 1,000,000 and select on 1,000,000.. (the head)
#: and 2,000,000.. (the segmenter); sim.segmenter_iou renders 3,000,000..; recordings of worlds no
#: recipe uses (a distillation's, in tests) are made from 5,000,000 on.
HELD_OUT_RANDOM_SEEDS = range(4_000_000, 5_000_000)
HELD_OUT_RANDOM_SEED = HELD_OUT_RANDOM_SEEDS.start
#: The held-out range as messages and help texts write it.
HELD_OUT_RANDOM_SEEDS_TEXT = f"{HELD_OUT_RANDOM_SEEDS.start:,}-{HELD_OUT_RANDOM_SEEDS.stop - 1:,}"


@dataclass(frozen=True)
@checked("target")
class TargetSpec:
    body: Annotated[str, In(nonempty=True)]
    prompt: str = ""


@dataclass(frozen=True)
@checked("world")
class WorldFile:
    """A world file's keys (sim/worlds/map1.yaml): the schema ``load_world`` reads it with."""

    # The MuJoCo scene, relative to the world file.
    scene: Annotated[str, In(nonempty=True)] = ""
    target: TargetSpec = TargetSpec("target")
    name: str = ""
    # Where the target stands (x m, y m, yaw rad); null: where the scene puts it.
    target_pose: Annotated[tuple[float, float, float], In(ge=-100, le=100, each=True)] | None = None
    goal_distance_m: Annotated[float, In(gt=0, le=5, unit="m")] = 1.0
    starts: Annotated[str, In(choices=("train", "test"))] = "test"
    # Other bodies of the target's kind (the chairs that are not the target): lm-eval counts the
    # episodes that end in front of one.
    others: tuple[Annotated[str, In(nonempty=True)], ...] = ()


@dataclass(frozen=True)
class World:
    name: str
    path: Path
    scene: Path
    target_body: str
    prompt: str
    target_pose: tuple[float, float, float] | None
    goal_distance_m: float
    starts_grid: str
    others: tuple[str, ...] = ()
    # The seed of a randomised world (``random:<seed>``); None for a world file.
    seed: int | None = None

    @property
    def spec(self) -> str:
        """What names this world to another process (the mock's ``--world``)."""
        return f"{RANDOM_PREFIX}{self.seed}" if self.seed is not None else str(self.path)

    @property
    def slug(self) -> str:
        """A file name for it (lm-eval's default output directory)."""
        return f"random-{self.seed}" if self.seed is not None else self.path.stem

    def goal_pose(self, target: tuple[float, float, float]) -> tuple[float, float, float]:
        """``goal_distance_m`` in front of the target's seat, facing it."""
        return goal_in_front(target, self.goal_distance_m)

    def starts(self, goal: tuple[float, float, float], grid: str | None = None) -> list[Start]:
        """The thesis' start poses around ``goal`` (``train``: 715, ``test``: 98)."""
        grid = grid or self.starts_grid
        if grid not in ("train", "test"):
            raise UserError(f"start grid {grid!r} must be train or test")
        params = TRAIN_GRID if grid == "train" else TEST_GRID
        return [start_at(goal, r, a, o) for r, a, o in itertools.product(params["R"], params["A"], params["O"])]


def grid_size(grid: str) -> int:
    """How many starts a grid has (``test``: 98, ``train``: 715)."""
    params = TRAIN_GRID if grid == "train" else TEST_GRID
    return math.prod(len(values) for values in params.values())


def start_at(goal: tuple[float, float, float], radius_m: float, approach_deg: float, heading_deg: float) -> Start:
    """The start R m from the goal position, A deg from the target's front, heading O deg from the goal's."""
    gx, gy, gyaw = goal
    angle = gyaw + math.pi + math.radians(approach_deg)  # from the goal pose, away from the target
    yaw = gyaw + math.radians(heading_deg)
    pose = (gx + radius_m * math.cos(angle), gy + radius_m * math.sin(angle), math.atan2(math.sin(yaw), math.cos(yaw)))
    return Start(radius_m, approach_deg, heading_deg, pose)


def whole_number(text: str) -> bool:
    """Whether ``text`` is a seed's digits: ASCII ones only (``"²".isdigit()``, but ``int`` refuses it)."""
    return text.isascii() and text.isdigit()


def seed_range(text: str) -> tuple[int, int] | None:
    """``FIRST+COUNT`` (randomised worlds FIRST .. FIRST+COUNT-1) as two whole numbers; None if not."""
    first, _, count = text.partition("+")
    if not (whole_number(first) and whole_number(count)):
        return None
    return int(first), int(count)


def random_seed(name: str) -> int | None:
    """The seed of a ``random:<seed>`` world name; None for any other name."""
    if not name.startswith(RANDOM_PREFIX):
        return None
    text = name[len(RANDOM_PREFIX):]
    if not whole_number(text) or len(text) > 12:
        raise UserError(f"world {name!r}: a randomised world is random:<seed>, the seed a whole number "
                        f"(lm-eval's held-out sweeps: {HELD_OUT_RANDOM_SEEDS_TEXT})")
    return int(text)


def load_random_world(seed: int) -> World:
    """The randomised world of ``seed`` as a ``World`` (its target, goal distance, other chairs)."""
    from sim.procedural import GOAL_DISTANCE_M, RandomWorld, scene_path

    drawn = RandomWorld.sample(seed)
    return World(name=f"{RANDOM_WORLD_NAME}{seed}", path=scene_path(), scene=scene_path(), target_body="target",
                 prompt="chair", target_pose=drawn.target_pose, goal_distance_m=GOAL_DISTANCE_M, starts_grid="test",
                 others=tuple(drawn.others), seed=seed)


def other_poses(world: World) -> dict[str, tuple[float, float, float]]:
    """Where the world's other bodies of the target's kind stand (x m, y m, yaw rad)."""
    if world.seed is not None:
        from sim.procedural import RandomWorld

        bodies = RandomWorld.sample(world.seed).bodies
        return {name: tuple(bodies[name]) for name in world.others}
    from sim.scene import body_poses

    return body_poses(world.scene, world.others)


def world_path(name_or_path: str) -> Path:
    if name_or_path.lower().replace(" ", "") in WORLD_NAMES:
        return Path(str(resources.files("sim") / "worlds" / f"{name_or_path.lower().replace(' ', '')}.yaml"))
    path = Path(name_or_path)
    if not path.exists():  # anything else there (a FIFO, a directory) read_yaml names
        raise UserError(f"world {name_or_path!r} is neither one of {', '.join(WORLD_NAMES)}, random:<seed> "
                        "nor a world file")
    return path


def load_world(name_or_path: str) -> World:
    seed = random_seed(name_or_path)
    if seed is not None:
        return load_random_world(seed)
    path = world_path(name_or_path)
    data = read_yaml(path, "world file")
    try:
        spec = build_dataclass(WorldFile, data)
    except UserError as exc:
        raise UserError(f"world file {path}: {exc} (see sim/worlds/map1.yaml)") from None
    scene = (path.parent / spec.scene).resolve()
    if not scene.is_file():
        raise UserError(f"world file {path}: its scene {spec.scene} is not a file (paths are relative to the world file)")
    return World(name=spec.name or path.stem, path=path, scene=scene, target_body=spec.target.body,
                 prompt=spec.target.prompt, target_pose=spec.target_pose, goal_distance_m=spec.goal_distance_m,
                 starts_grid=spec.starts, others=tuple(spec.others))


def ended_at_other(final: tuple[float, float, float], others: dict[str, tuple[float, float, float]],
                   goal: tuple[float, float, float], reach_m: float = 1.8, facing_deg: float = 25.0,
                   clear_m: float = 0.5) -> str | None:
    """The other body an episode ended in front of, or None: the final pose within ``reach_m`` of
    it, it within ``facing_deg`` of the robot's heading, and the pose more than ``clear_m`` from the
    goal pose (so a target with a neighbour close beside it is not counted against it)."""
    x, y, yaw = final
    if math.hypot(x - goal[0], y - goal[1]) <= clear_m:
        return None
    for name, (ox, oy, _) in others.items():
        bearing = wrap_deg(math.degrees(math.atan2(oy - y, ox - x) - yaw))
        if math.hypot(ox - x, oy - y) <= reach_m and abs(bearing) <= facing_deg:
            return name
    return None


def fingerprint(world: World) -> tuple:
    """What a world is, whatever its file is called: its scene's bytes, the target and where it stands."""
    digest = hashlib.sha256(world.scene.read_bytes()).hexdigest()
    pose = tuple(round(v, 3) for v in world.target_pose) if world.target_pose else None
    return digest, world.target_body, pose, round(world.goal_distance_m, 3)


def evaluation_world_like(world: World, grid: str) -> str | None:
    """The held-out world that ``world`` is (by name or by content), collected on ``grid``, or None.

    MAP 2 is MAP 1's room and chair from the test starts, so MAP 1's content on the train grid is
    MAP 1 and on the test grid MAP 2; a world whose content no training world has (a moved chair, a
    new room, a new chair) is held out whatever the grid.
    """
    if world.path.stem in EVALUATION_WORLDS:
        return load_world(world.path.stem).name
    mine = fingerprint(world)
    training = {fingerprint(load_world(name)) for name in WORLD_NAMES if name not in EVALUATION_WORLDS}
    for name in EVALUATION_WORLDS:
        held_out = load_world(name)
        if fingerprint(held_out) == mine and (mine not in training or grid == held_out.starts_grid):
            return held_out.name
    return None


def spread(starts: list, count: int | None) -> list:
    """``count`` starts balanced over the grid's radii, approach angles and headings.

    The grid is ordered radius x approach x heading, so taking every k-th start can land on one
    heading only (k = 7 picks only the starts facing away). Each pick is instead the start whose
    radius, approach and heading have been used least so far (grid order breaks ties), and the
    picks come back in grid order: any 7 of the 98 test starts cover all 7 headings and angles.
    """
    if not count or count >= len(starts):
        return starts
    uses: dict[tuple[str, float], int] = {}
    keys = [(("R", s.radius_m), ("A", s.approach_deg), ("O", s.heading_deg)) for s in starts]
    chosen: set[int] = set()
    for _ in range(count):
        best = min((i for i in range(len(starts)) if i not in chosen),
                   key=lambda i: (sum(uses.get(k, 0) for k in keys[i]), i))
        chosen.add(best)
        for k in keys[best]:
            uses[k] = uses.get(k, 0) + 1
    return [starts[i] for i in sorted(chosen)]
