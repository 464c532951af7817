"""``lm-eval``: the thesis' test protocol on a world, through the real chain, scored and plotted.

    lm-eval --world map2 --model BUNDLE [--episodes N] [--out DIR]
    lm-eval --world map2 --expert            # checks the harness: must score 100% relaxed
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

from configs.errors import UserError, run_reporting_errors
from drivers.base import VIEWS, DriverError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lm-eval", description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="map2", help="map1 ... map5 or a world YAML file (default map2)")
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", metavar="BUNDLE", help="bundle directory from lm-export")
    who.add_argument("--expert", action="store_true", help="evaluate the demonstration expert (checks the harness)")
    parser.add_argument("--episodes", type=int, help="evaluate this many starts, balanced over radii, angles and headings (default: all)")
    parser.add_argument("--rate", type=float, help="control rate in Hz (loop.rate_hz), as for lm-run")
    parser.add_argument("--grid", choices=["test", "train"], help="start grid (default: the world's)")
    parser.add_argument("--out", metavar="DIR", help="report.json, trajectories.png, com.png (default eval/<world>-<model>)")
    parser.add_argument("--config", metavar="FILE", help="YAML file layered over configs/runtime.yaml and sim.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("-q", "--quiet", action="store_true")
    return parser


def run(args: argparse.Namespace) -> int:
    from drivers.factory import make_driver
    from runtime.cli import load_policy, startup_check
    from runtime.report import fallback_counts
    from sim.evaluate import SimLink, evaluation_report, format_table, run_episode
    from sim.expert import ExpertPolicy
    from sim.plots import plot_report
    from sim.settings import load_sim_config
    from sim.world import load_world, spread

    say = (lambda text: None) if args.quiet else (lambda text: print(f"lm-eval: {text}", file=sys.stderr))
    rate = [f"loop.rate_hz={args.rate}"] if args.rate is not None else []
    config = load_sim_config(args.config, [*args.overrides, *rate])
    world = load_world(args.world)
    model_name = "expert" if args.expert else str(Path(args.model))
    policy = None if args.expert else load_policy(args, config, say)[1]
    oracle = policy is not None and policy.oracle
    robot = f"lastmeter/eval-{os.getpid()}"
    config = dataclasses.replace(config, zenoh=dataclasses.replace(config.zenoh, robot=robot))
    out_dir = Path(args.out) if args.out else Path("eval") / f"{world.path.stem}-{Path(model_name).name}"
    records, rate_check = [], None
    started = time.monotonic()
    driver = make_driver("mock", config, policy.streams if policy is not None else VIEWS, world=str(world.path),
                         target_masks=oracle)
    link = None
    try:
        try:
            driver.connect()
        except DriverError as exc:  # the mock did not come up: its own reason, from its log
            raise UserError(str(exc)) from None
        link = SimLink(driver.endpoint, robot)
        info = link.info()
        goal = tuple(info["goal_pose"])
        if policy is None:
            policy = ExpertPolicy(goal, link.pose, config.expert)
        goal_frames = driver.goal_frames()
        policy.set_goal({v: f.image for v, f in goal_frames.frames.items()}, world.prompt)
        if not args.expert:  # a bundle too slow for the rate would only collect too_many_misses
            rate_check = startup_check(policy, driver, config, say)
            policy.reset_counts()
        starts = spread(world.starts(goal, args.grid), args.episodes)
        say(f"{world.name}: {len(starts)} starts, goal {tuple(round(v, 2) for v in goal)}, model {model_name}")
        for index, start in enumerate(starts, 1):
            record = run_episode(policy, driver, link, config, start, goal)
            records.append(record)
            ok = sum(r.score.relaxed for r in records)
            say(f"[{index}/{len(starts)}] {start.label}: {record.outcome}, T {record.score.translation_m * 100:.1f} cm, "
                f"R {record.score.rotation_deg:+.1f} deg, {record.steps} steps; relaxed {ok}/{index}")
    finally:
        driver.stop()
        driver.close()
        if link is not None:
            link.close()
    report = evaluation_report(world.name, model_name, records, goal, {
        "target_pose": info["target_pose"], "world_file": str(world.path), "rate_hz": config.loop.rate_hz,
        "wall_time_s": time.monotonic() - started, "precision": None if args.expert else policy.manifest.precision,
        "startup_check": rate_check.to_dict() if rate_check else None,
        "fallback": None if args.expert else fallback_counts(policy)})
    if report.get("fallback"):
        say(f"int8 near ties stepped in fp32: {report['fallback']['fallback_steps']} of {report['fallback']['steps']} steps")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    plots = plot_report(report, out_dir)
    print(format_table([report]))
    print(f"wrote {out_dir / 'report.json'}" + (f", {', '.join(p.name for p in plots)}" if plots else "")
          + f" in {report['wall_time_s']:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.ERROR, format="lm-eval: %(levelname)s: %(message)s")
    args = build_parser().parse_args(argv)
    return run_reporting_errors("lm-eval", lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
