"""``lm-eval``: the thesis' test protocol on a world, through the real chain, scored and plotted.

    lm-eval --world map2 --model BUNDLE [--episodes N] [--out DIR]
    lm-eval --world map2 --expert            # checks the harness: must score 100% relaxed
    lm-eval --robot spot --world map5 --model BUNDLE   # through the Spot driver and a simulated Spot
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path

from configs.errors import UserError, add_debug_flag, run_reporting_errors
from configs.loader import check_output_dir, int_in
from drivers.base import VIEWS, DriverError
from sim.world import HELD_OUT_RANDOM_SEED, HELD_OUT_RANDOM_SEEDS_TEXT, grid_size


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lm-eval", description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="map2",
                        help="map1 ... map5, a world YAML file, random:SEED (a randomised world), or random:SEED+N "
                             "(N randomised worlds from SEED, the starts dealt out among them; seeds "
                             f"{HELD_OUT_RANDOM_SEEDS_TEXT} are no recipe's) (default map2)")
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", metavar="BUNDLE", help="bundle directory from lm-export")
    who.add_argument("--expert", action="store_true", help="evaluate the demonstration expert (checks the harness)")
    parser.add_argument("--episodes", type=int_in(1, 100_000), help="evaluate this many starts, balanced over radii, angles and headings (default: all)")
    parser.add_argument("--rate", type=float, help="control rate in Hz (loop.rate_hz), as for lm-run")
    parser.add_argument("--grid", choices=["test", "train"], help="start grid (default: the world's)")
    parser.add_argument("--out", metavar="DIR", help="report.json, trajectories.png, com.png (default eval/<world>-<model>)")
    parser.add_argument("--mask-noise", action="store_true",
                        help="with oracle masks: the mock publishes imperfect ones (mask_noise: in configs/sim.yaml)")
    parser.add_argument("--robot", choices=["mock", "spot"], default="mock",
                        help="mock: lm-mock-robot over Zenoh; spot: the Spot driver over bosdyn-client against a "
                             "simulated Spot with Spot's body cameras (sim/spot_eval.py)")
    parser.add_argument("--rgb", action="store_true", help="--robot spot: colour body cameras (default greyscale, "
                                                          "as on most Spot units)")
    parser.add_argument("--spot-image-size",
                        help="--robot spot: HEIGHTxWIDTH of each body camera (default 480x640, a real Spot's)")
    parser.add_argument("--workers", type=int_in(1, 64), default=1,
                        help="evaluate in this many processes, each with its own mock robot (default 1; a sweep "
                             "of randomised worlds runs each world on a mock of its own, this many at a time)")
    parser.add_argument("--ray", action="store_true",
                        help="run the --workers shares as Ray tasks, each with its own mock robot, on the cluster "
                             "RAY_ADDRESS names or a local instance (pip install .[scale]; ray: in configs/sim.yaml)")
    parser.add_argument("--config", metavar="FILE", help="YAML file layered over configs/runtime.yaml and sim.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("-q", "--quiet", action="store_true")
    add_debug_flag(parser)
    return parser


def eval_config(args: argparse.Namespace):
    """The settings an evaluation runs with: the files and ``--set``, then ``--rate`` and ``--mask-noise``."""
    from sim.settings import load_sim_config

    rate = [f"loop.rate_hz={args.rate}"] if args.rate is not None else []
    noise = ["mask_noise.enabled=true"] if args.mask_noise else []
    return load_sim_config(args.config, [*args.overrides, *rate, *noise])


def evaluate_share(args: argparse.Namespace, config, world, worker: int = 0, workers: int = 1) -> dict:
    """Evaluate every ``workers``-th start from the ``worker``-th on a robot of its own (a mock, or a
    simulated Spot driven through the Spot driver)."""
    from runtime.cli import load_policy

    prefix = f"[worker {worker + 1}/{workers}] " if workers > 1 else ""
    say = (lambda text: None) if args.quiet else (lambda text: print(f"lm-eval: {prefix}{text}", file=sys.stderr))
    policy = None if args.expert else load_policy(args, config, say)[1]
    oracle = policy is not None and policy.oracle
    if args.mask_noise and not oracle:
        raise UserError("--mask-noise perturbs the oracle masks: evaluate a bundle with --set grounding.source=oracle")
    if args.robot == "spot":
        if oracle:
            raise UserError("--robot spot has no simulator masks: evaluate a bundle with its own segmenter "
                            "(grounding.source=auto or segmenter)")
        return _spot_share(args, config, world, policy, worker, workers, say)
    return _mock_share(args, config, world, policy, worker, workers, say)


def _mock_share(args, config, world, policy, worker, workers, say) -> dict:
    from drivers.factory import make_driver
    from sim.evaluate import SimLink

    oracle = policy is not None and policy.oracle
    robot = f"lastmeter/eval-{os.getpid()}"
    config = dataclasses.replace(config, zenoh=dataclasses.replace(config.zenoh, robot=robot))
    mock_args = ("--mask-noise", f"--set=mask_noise.seed={config.mask_noise.seed + worker}") if args.mask_noise else ()
    driver = make_driver("mock", config, policy.streams if policy is not None else VIEWS, world=world.spec,
                         target_masks=oracle, mock_args=mock_args)
    link = None
    try:
        try:
            driver.connect()
        except DriverError as exc:  # the mock did not come up: its own reason, from its log
            raise UserError(str(exc)) from None
        link = SimLink(driver.endpoint, robot)
        info = link.info()

        def goal_views() -> dict:
            return {v: f.image for v, f in driver.goal_frames().frames.items()}

        return _episodes(args, config, world, policy, driver, link, tuple(info["goal_pose"]), goal_views, info,
                         worker, workers, say)
    finally:
        driver.stop()
        driver.close()
        if link is not None:
            link.close()


def _spot_share(args, config, world, policy, worker, workers, say) -> dict:
    from drivers.factory import make_driver
    from runtime.bundles import bundle_kind
    from runtime.spot_rig import apply_robot_calibration
    from sim.spot_eval import SpotSimLink, simulated_spot

    size = spot_image_size(args)
    with simulated_spot(world, config, args.rgb, size) as (config, spot):
        credentials = (spot.state.username, spot.state.password)
        driver = make_driver("spot", config, policy.streams if policy is not None else VIEWS,
                             credentials=lambda: credentials, say=say, loop_period_s=config.loop.period_s)
        link = SpotSimLink(spot)
        try:
            try:
                driver.connect()
            except DriverError as exc:
                raise UserError(f"the simulated Spot: {exc}") from None
            if not driver.wait_for_frames(config.connect_timeout_s):
                raise UserError("the simulated Spot sent no frames from every camera")
            if policy is not None and bundle_kind(policy.manifest) == "geometry":
                apply_robot_calibration(policy, driver, config, say)
            return _episodes(args, config, world, policy, driver, link, spot.goal_pose, link.goal_views, link.info(),
                             worker, workers, say)
        finally:
            driver.stop()
            driver.close()


def spot_image_size(args: argparse.Namespace) -> tuple[int, int]:
    """``--spot-image-size`` (rows, columns), a real Spot's 480x640 when not given."""
    from configs.loader import parse_image_size
    from sim.spot_rig import SPOT_IMAGE_SIZE

    return parse_image_size(args.spot_image_size, "--spot-image-size") if args.spot_image_size else SPOT_IMAGE_SIZE


def _episodes(args, config, world, policy, driver, link, goal, goal_views, info, worker, workers, say) -> dict:
    """This share's episodes on a connected robot: the goal set, the start-up check, then each start."""
    from runtime.cli import startup_check
    from runtime.report import fallback_counts
    from sim.evaluate import run_episode
    from sim.expert import ExpertPolicy
    from sim.world import spread

    model_name = "expert" if args.expert else str(Path(args.model))
    records, rate_check = [], None
    if policy is None:
        policy = ExpertPolicy(goal, link.pose, config.expert)

    def set_goal() -> None:
        policy.set_goal(goal_views(), world.prompt)

    set_goal()
    if not args.expert:  # a bundle too slow for the rate would only collect too_many_misses
        rate_check, _ = startup_check(policy, driver, config, say)  # an evaluation keeps its rate
        policy.reset_counts()
    starts = spread(world.starts(goal, args.grid), args.episodes)
    mine = list(range(worker, len(starts), workers))
    say(f"{world.name}: {len(mine)} of {len(starts)} starts, goal {tuple(round(v, 2) for v in goal)}, model {model_name}"
        + (" (through the Spot driver)" if args.robot == "spot" else ""))
    for done, index in enumerate(mine, 1):
        start = starts[index]
        if args.mask_noise and done > 1:
            set_goal()  # the goal's masks get their own noise each episode, as its views would from a segmenter
        record = run_episode(policy, driver, link, config, start, goal)
        records.append((index, record))
        ok = sum(r.score.relaxed for _, r in records)
        say(f"[{done}/{len(mine)}] {start.label}: {record.outcome}, T {record.score.translation_m * 100:.1f} cm, "
            f"R {record.score.rotation_deg:+.1f} deg, {record.steps} steps; relaxed {ok}/{done}")
    return {"records": records, "info": info, "goal": goal, "rate_hz": config.loop.rate_hz,
            "precision": None if args.expert else policy.manifest.precision,
            "startup_check": rate_check.to_dict() if rate_check else None,
            "fallback": None if args.expert else fallback_counts(policy)}


def _worker(job: tuple) -> dict:
    args, config, world, worker, workers = job
    logging.basicConfig(level=logging.ERROR, format="lm-eval: %(levelname)s: %(message)s")
    return evaluate_share(args, config, world, worker, workers)


def _indexed(job: tuple) -> tuple:
    function, index, item = job
    return index, function(item)


def local_map(function, jobs: list, workers: int) -> list:
    """``[function(job) for job in jobs]`` in ``workers`` spawned processes, in the jobs' order.
    The first job to fail ends the whole map at once (the pool's other robots stopped) instead of
    after every other share has run: a sweep's world whose start-up check refuses the bundle
    says so in its first minute, not at the end of the run."""
    import multiprocessing

    parts: dict[int, object] = {}
    with multiprocessing.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        for index, part in pool.imap_unordered(_indexed, [(function, i, job) for i, job in enumerate(jobs)]):
            parts[index] = part
    return [parts[i] for i in range(len(jobs))]


def merged_fallback(parts: list[dict]) -> dict | None:
    counts = [p["fallback"] for p in parts if p["fallback"]]
    if not counts:
        return None
    return {"margin": counts[0]["margin"], "steps": sum(c["steps"] for c in counts),
            "fallback_steps": sum(c["fallback_steps"] for c in counts)}


def ended_at_others(world, records, goal) -> dict:
    """For a world with other bodies of the target's kind (its file's ``others``): which one each
    episode ended in front of (``sim.world.ended_at_other``), and how many did."""
    if not world.others:
        return {}
    from sim.world import ended_at_other, other_poses

    poses = other_poses(world)
    ends = [ended_at_other(tuple(r.final_pose), poses, tuple(goal)) for r in records]
    return {"others": {name: list(pose) for name, pose in poses.items()}, "ended_at": ends,
            "ended_at_other": sum(e is not None for e in ends)}


def eval_worlds(name: str, starts: int) -> list:
    """``--world``'s worlds: one, or for ``random:<first>+<count>`` that many randomised worlds
    (each gets every count-th of the ``starts`` starts, so the grid is covered once over them)."""
    from sim.world import RANDOM_PREFIX, load_world, seed_range

    if not (name.startswith(RANDOM_PREFIX) and "+" in name):
        return [load_world(name)]
    worlds = seed_range(name[len(RANDOM_PREFIX):])
    if worlds is None or not 1 <= worlds[1] <= starts:
        raise UserError(f"--world {name!r}: a sweep is random:<first seed>+<count of worlds>, at most one world per "
                        f"start ({starts} here), e.g. random:{HELD_OUT_RANDOM_SEED}+49")
    first, count = worlds
    return [load_world(f"{RANDOM_PREFIX}{first + i}") for i in range(count)]


def sweep_report(worlds: list, parts: list[dict]) -> dict:
    """What a sweep adds to the report: each world's goal, episodes and figures, each episode's
    world, and the episodes that ended in front of one of its other chairs (``ended_at_others``,
    world by world)."""
    rows, world_of, ends = [], {}, {}
    for world, part in zip(worlds, parts):
        indices, mine = [i for i, _ in part["records"]], [r for _, r in part["records"]]
        others = ended_at_others(world, mine, part["goal"])
        for index, end in zip(indices, others.get("ended_at", [None] * len(mine))):
            world_of[index], ends[index] = world.name, end
        rows.append({"world": world.name, "goal_pose": list(part["goal"]), "target_pose": part["info"]["target_pose"],
                     "others": others.get("others", {}), "episodes": len(mine),
                     "relaxed": sum(r.score.relaxed for r in mine), "strict": sum(r.score.strict for r in mine)})
    order = sorted(world_of)
    return {"worlds": rows, "episode_worlds": [world_of[i] for i in order], "ended_at": [ends[i] for i in order],
            "ended_at_other": sum(ends[i] is not None for i in order)}


def run(args: argparse.Namespace) -> int:
    from sim.evaluate import evaluation_report, format_loop_summary, format_table, loop_summary
    from sim.plots import plot_report
    from sim.spot_rig import SpotCameras

    started = time.monotonic()
    config = eval_config(args)  # every setting checked once, here, before any worker or mock
    if args.robot != "spot" and (args.rgb or args.spot_image_size):
        raise UserError("--rgb and --spot-image-size choose the simulated Spot's cameras: use them with --robot spot")
    if args.spot_image_size:
        spot_image_size(args)  # refused here, before any worker
    grid_starts = grid_size(args.grid or "test")
    worlds = eval_worlds(args.world, min(args.episodes or grid_starts, grid_starts))
    world, sweep = worlds[0], len(worlds) > 1
    model_name = "expert" if args.expert else str(Path(args.model))
    slug = f"random-{world.seed}+{len(worlds)}" if sweep else world.slug
    out_dir = Path(args.out) if args.out else Path("eval") / f"{slug}-{Path(model_name).name}"
    check_output_dir(out_dir, "--out")  # before the first episode, not after the last
    # One share per worker on one world; in a sweep, one share per world (world i: every len-th start).
    jobs = ([(args, config, w, i, len(worlds)) for i, w in enumerate(worlds)] if sweep
            else [(args, config, world, w, args.workers) for w in range(args.workers)])
    if args.ray:
        from sim.ray_engine import ray_map

        parts = [part for _, part in sorted(ray_map(_worker, jobs, config.ray), key=lambda pair: pair[0])]
    elif len(jobs) == 1:
        parts = [evaluate_share(args, config, world)]
    else:
        parts = local_map(_worker, jobs, args.workers)
    records = [record for _, record in sorted((pair for part in parts for pair in part["records"]), key=lambda p: p[0])]
    head = parts[0]
    others = sweep_report(worlds, parts) if sweep else ended_at_others(world, records, head["goal"])
    name = f"random worlds {world.seed}..{world.seed + len(worlds) - 1}" if sweep else world.name
    report = evaluation_report(name, model_name, records, head["goal"], {
        "target_pose": head["info"]["target_pose"], "world_file": str(world.path), "rate_hz": head["rate_hz"],
        "wall_time_s": time.monotonic() - started, "precision": head["precision"],
        "startup_check": head["startup_check"], "fallback": merged_fallback(parts), "workers": args.workers,
        "engine": "ray" if args.ray else "local",
        "mask_noise": args.mask_noise, "loop": loop_summary(records), "robot": args.robot, "spot_cameras": (
            SpotCameras(spot_image_size(args), greyscale=not args.rgb).describe() if args.robot == "spot" else None), **others})
    if report.get("fallback"):
        print(f"lm-eval: int8 near ties stepped in fp32: {report['fallback']['fallback_steps']} of "
              f"{report['fallback']['steps']} steps", file=sys.stderr)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    plots = [] if sweep else plot_report(report, out_dir)  # a sweep's worlds have a frame each
    print(format_table([report]))
    print(format_loop_summary(report["loop"]))
    if sweep:
        print(f"{len(worlds)} worlds, {sum(1 for row in others['worlds'] if row['relaxed'] == row['episodes'])} "
              "with every episode reached (relaxed)")
    if others.get("others") or sweep:
        print(f"ended in front of another {world.prompt.split()[-1] if world.prompt else 'object'}: "
              f"{others['ended_at_other']} of {len(records)} episodes")
    print(f"wrote {out_dir / 'report.json'}" + (f", {', '.join(p.name for p in plots)}" if plots else "")
          + f" in {report['wall_time_s']:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.ERROR, format="lm-eval: %(levelname)s: %(message)s")
    args = build_parser().parse_args(argv)
    return run_reporting_errors("lm-eval", lambda: run(args), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
