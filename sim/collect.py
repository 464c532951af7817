"""``lm-collect``: expert demonstrations from the thesis' training starts, one MCAP per episode.

The expert drives the mock robot's kinematics and renderer in-process, stepping the clock by
one control period at a time instead of waiting for it: the same views, actions and poses a run
through ``lm-run --record`` gives, 715 episodes in minutes instead of an hour.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

from configs.errors import UserError, add_debug_flag, run_reporting_errors
from configs.loader import check_output_dir, int_in, parse_image_size
from sim.world import HELD_OUT_RANDOM_SEEDS, HELD_OUT_RANDOM_SEEDS_TEXT, RANDOM_PREFIX, RANDOM_WORLD_NAME  # --world random: each episode's world is random:<seed> (sim/procedural.py)
from drivers.base import VIEWS, target_stream
from sim.spot_rig import SpotCameras, spot_world_renderer


class _Cameras:
    """One episode's views and target masks at a pose: the mock's four cameras, or Spot's rig."""

    def __init__(self, world_file: str, image_size: tuple[int, int], spot: SpotCameras | None) -> None:
        from sim.world import load_world, random_seed

        seed = random_seed(world_file)
        world = load_world(world_file) if seed is None else None
        self.world = world.name if world is not None else f"{RANDOM_WORLD_NAME}{seed}"
        self.rig = spot.rig() if spot is not None else None
        if self.rig is not None:
            self.renderer = spot_world_renderer(self.rig, world_file)
        elif world is None:  # a randomised world, made from its seed
            from sim.procedural import RandomWorld, procedural_renderer

            self.renderer = procedural_renderer(image_size)
            RandomWorld.sample(seed).apply(self.renderer)
        else:
            self.renderer = _renderer(world, image_size)

    def views(self, pose) -> dict[str, np.ndarray]:
        return self.rig.views(self.renderer, *pose) if self.rig else self.renderer.render(*pose)

    def target_masks(self, pose) -> dict[str, np.ndarray]:
        """Each view's mask of the target alone (the simulator's segmentation)."""
        if self.rig:
            return self.rig.target_masks(self.renderer, *pose)
        return {view: self.renderer.target_mask(view, *pose) for view in VIEWS}


def collect_episode(task) -> dict:
    """Run the expert from one start and record it; returns a summary for the index."""
    world_file, start, goal, config, out_path, image_size, max_steps, target_masks, spot = task
    from runtime.recording import EpisodeRecorder
    from sim.expert import classes_to_logits, expert_rollout

    cameras = _Cameras(world_file, image_size, spot)
    steps, reached = 0, False
    rig = {"rig": "spot", "spot_cameras": spot.describe()} if spot else {"rig": "mock"}
    with EpisodeRecorder(out_path, metadata={"world": cameras.world, "start": start.label, "goal": json.dumps(goal),
                                             "source": "lm-collect expert", **rig}) as recorder:
        recorder.views("goal", cameras.views(goal), 0.0)
        if target_masks:
            record_target_masks(recorder, cameras, "goal", goal, 0.0)
        for step, stamp, pose, classes, command in expert_rollout(start.pose, goal, config, max_steps):
            recorder.views("cam", cameras.views(pose), stamp)
            if target_masks:
                record_target_masks(recorder, cameras, "cam", pose, stamp)
            recorder.pose(pose, stamp)
            recorder.json("/decision", {"step": step, "logits": classes_to_logits(classes)[0].tolist(),
                                        "classes": list(classes)}, stamp)
            steps += 1
            if command is None:
                reached = True
                break
            recorder.json("/cmd_vel", {"mode": command.mode.value, "x": command.x, "y": command.y, "yaw": command.yaw,
                                       "ttl": command.ttl_s}, stamp)
        recorder.json("/episode", {"start": start.label, "steps": steps, "reached": reached}, stamp)
    return {"file": out_path.name, "start": start.label, "steps": steps, "reached": reached}


def record_target_masks(recorder, cameras: _Cameras, prefix: str, pose, stamp: float) -> None:
    """Each view's target mask (the renderer's segmentation) as the lossless stream ``<view>_target``."""
    for view, mask in cameras.target_masks(pose).items():
        recorder.image(f"/{prefix}/{target_stream(view)}", mask.astype(np.uint8) * 255, stamp, view, lossless=True)


_RENDERERS: dict = {}


def _renderer(world, image_size):
    # One renderer per worker process and world: building the GL context is the slow part.
    key = (str(world.path), image_size)
    if key not in _RENDERERS:
        from sim.scene import SceneRenderer

        placed = {world.target_body: world.target_pose} if world.target_pose else None
        _RENDERERS[key] = SceneRenderer(world.scene, image_size, VIEWS, body_poses=placed, target_body=world.target_body)
    return _RENDERERS[key]


def main(argv: list[str] | None = None) -> int:
    from sim.settings import load_sim_config
    from sim.world import evaluation_world_like, load_world, spread

    parser = argparse.ArgumentParser(prog="lm-collect", description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="map1",
                        help="map1, a world YAML, or random: each episode in a randomised world of its own "
                             "(sim/procedural.py; MAPs 2-5 are for evaluation only) (default map1)")
    parser.add_argument("--seed", type=int_in(0, 2**32 - 1), default=0, help="--world random: seed of the first world (then +1 each)")
    parser.add_argument("--per-world", type=int_in(1, 10_000), default=1, metavar="K",
                        help="--world random: K episodes in each world, from starts of their own (the recordings a "
                             "robot makes in the rooms it will work in; default 1)")
    parser.add_argument("--grid", choices=["train", "test"], default="train")
    parser.add_argument("--episodes", type=int_in(1, 1_000_000), help="this many starts spread over the grid (default all)")
    parser.add_argument("--out", default="data/map1", help="directory for the episode MCAPs and index.json")
    parser.add_argument("--image-size", help="HEIGHTxWIDTH of the recorded views (default 224x224), or with --rig "
                                              "spot of each body camera (default 240x320)")
    parser.add_argument("--rig", choices=["mock", "spot"], default="mock",
                        help="mock: the mock's four colour cameras; spot: Spot's five body cameras, greyscale, "
                             "assembled into the four views as the Spot driver does (sim/spot_rig.py)")
    parser.add_argument("--rgb", action="store_true", help="--rig spot: colour body cameras")
    parser.add_argument("--max-steps", type=int_in(1, 100_000), default=400)
    parser.add_argument("--workers", type=int_in(1, 256), default=1, help="parallel processes")
    parser.add_argument("--target-masks", action="store_true",
                        help="also record each view's target mask (for training gsam2-head on oracle masks)")
    parser.add_argument("--config", metavar="FILE")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    add_debug_flag(parser)
    args = parser.parse_args(argv)

    def action() -> int:
        config = load_sim_config(args.config, args.overrides)
        if args.rgb and args.rig != "spot":
            raise UserError("--rgb chooses Spot's body cameras' kind: use it with --rig spot")
        image_size = parse_image_size(args.image_size or ("240x320" if args.rig == "spot" else "224x224"))
        spot = SpotCameras(image_size, greyscale=not args.rgb) if args.rig == "spot" else None
        out = check_output_dir(args.out, "--out")
        if args.per_world > 1 and args.world != "random":
            raise UserError("--per-world deals episodes out among randomised worlds: use it with --world random")
        if args.world == "random":
            tasks = random_world_tasks(args, config, image_size, out, spot)
            world_name, goal = "random worlds", None
        else:
            world = load_world(args.world)
            if world.seed is not None:
                raise UserError(f"--world {args.world}: lm-collect draws its randomised worlds itself (--world random "
                                "--seed S), away from the seeds held out for lm-eval's sweeps")
            held_out = evaluation_world_like(world, args.grid)
            if held_out:
                raise UserError(f"--world {args.world} is {held_out}, an evaluation world held out from collection "
                                "(known by its scene and target, whatever its file is called): collect on map1 or "
                                "--world random")
            renderer = _renderer(world, image_size)
            goal = world.goal_pose(renderer.body_pose(world.target_body))
            starts = spread(world.starts(goal, args.grid), args.episodes)
            tasks = [(str(world.path), s, goal, config, out / f"episode_{i:04d}_{s.label}.mcap", image_size,
                      args.max_steps, args.target_masks, spot) for i, s in enumerate(starts)]
            world_name = world.name
        out.mkdir(parents=True, exist_ok=True)
        began = time.monotonic()
        results = []
        if args.workers > 1:
            with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
                for i, result in enumerate(pool.imap(collect_episode, tasks), 1):
                    results.append(result)
                    _progress(i, len(tasks), results, began)
        else:
            for i, task in enumerate(tasks, 1):
                results.append(collect_episode(task))
                _progress(i, len(tasks), results, began)
        sys.stderr.write("\n")
        index = {"world": world_name, "goal_pose": list(goal) if goal else None, "grid": args.grid, "image_size": list(image_size),
                 "rig": args.rig, **({"spot_cameras": spot.describe()} if spot else {}),
                 "episodes": results, "steps": sum(r["steps"] for r in results),
                 "wall_time_s": time.monotonic() - began}
        (out / "index.json").write_text(json.dumps(index, indent=2) + "\n")
        print(f"recorded {len(results)} episodes, {index['steps']} image-action pairs, "
              f"{sum(r['reached'] for r in results)} reached, in {index['wall_time_s']:.0f} s -> {out}")
        return 0

    return run_reporting_errors("lm-collect", action, debug=args.debug)


def random_world_tasks(args, config, image_size, out: Path, spot: SpotCameras | None = None) -> list[tuple]:
    """One task per episode: ``--per-world`` episodes in each randomised world (seed ``--seed + w``,
    its own goal), each from a random start around the goal, the world's starts drawn in turn from
    one generator of its seed (so a world's first start is the same whatever ``--per-world`` is)."""
    import numpy as np

    from sim.procedural import RandomWorld, random_start

    if not args.episodes:
        raise UserError("--world random needs --episodes N (one randomised world per episode, or per --per-world)")
    worlds = -(-args.episodes // args.per_world)
    held = HELD_OUT_RANDOM_SEEDS
    if args.seed < held.stop and args.seed + worlds > held.start:
        raise UserError(f"--seed {args.seed} with {worlds} worlds reaches seeds {HELD_OUT_RANDOM_SEEDS_TEXT}, "
                        "held out for lm-eval's sweeps: collect below or above them")
    tasks = []
    for w in range(worlds):
        seed = args.seed + w
        goal = RandomWorld.sample(seed).goal_pose
        rng = np.random.default_rng([seed, 23])
        for _ in range(min(args.per_world, args.episodes - len(tasks))):
            i = len(tasks)
            tasks.append((f"{RANDOM_PREFIX}{seed}", random_start(goal, rng), goal, config,
                          out / f"episode_{i:04d}_seed{seed}.mcap", image_size, args.max_steps, args.target_masks, spot))
    return tasks


def _progress(done: int, total: int, results: list, began: float) -> None:
    steps = sum(r["steps"] for r in results)
    sys.stderr.write(f"\r[{done}/{total}] episodes, {steps} pairs, {time.monotonic() - began:.0f} s")
    sys.stderr.flush()


if __name__ == "__main__":
    sys.exit(main())
