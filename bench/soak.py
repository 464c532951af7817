"""A soak: the runtime's chain against the mock robot, episode after episode, for M minutes.

    python -m bench.soak --minutes 60 [--model BUNDLE] [--world map2] [--set KEY=VALUE] [--out soak.json]

One runtime (this process: bundle, sessions, control loop, supervisor, Zenoh driver) and one
lm-mock-robot, as ``lm-run --mock`` has them; each episode resets the mock to the next start of the
world's test grid and runs the loop until it ends, as ``lm-eval`` does. After each episode it
samples this process's resident memory, open file descriptors and threads and the mock's resident
memory. It prints the samples after the first episode (the warm start) and at the end, the
episodes, steps, deadline misses and safety stops, and exits 1 when memory grew by more than
``--max-growth-mb`` or descriptors or threads grew after the first episode: a leak.
Without ``--model`` the built-in model drives (random weights: its episodes run to
``safety.max_episode_s``). ``--set safety.max_episode_s=20`` makes more, shorter episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path


def process_sample(pid: int | str = "self") -> dict:
    """Resident memory (MB), open file descriptors and threads of a process, from /proc."""
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    fields = dict(line.split(":", 1) for line in status if ":" in line)
    return {"rss_mb": int(fields["VmRSS"].split()[0]) / 1024, "threads": int(fields["Threads"]),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def main(argv: list[str] | None = None) -> int:
    from configs.errors import run_reporting_errors

    parser = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="how long to go on starting episodes")
    parser.add_argument("--model", help="bundle directory (default: the built-in model)")
    parser.add_argument("--world", default="map2", help="world whose test starts the episodes cycle through")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--max-growth-mb", type=float, default=50.0, help="resident memory growth that fails the soak")
    parser.add_argument("--out", help="write the samples and totals as JSON")
    args = parser.parse_args(argv)
    return run_reporting_errors("soak", lambda: soak(args))


def soak(args: argparse.Namespace) -> int:
    from drivers.factory import make_driver
    from runtime.cli import load_policy, startup_check
    from sim.evaluate import SimLink, run_episode
    from sim.settings import load_sim_config
    from sim.world import load_world

    say = lambda text: print(f"soak: {text}", file=sys.stderr, flush=True)
    config = load_sim_config(None, args.overrides)
    world = load_world(args.world)
    _, policy = load_policy(argparse.Namespace(model=args.model), config, say)
    robot = f"lastmeter/soak-{os.getpid()}"
    config = dataclasses.replace(config, zenoh=dataclasses.replace(config.zenoh, robot=robot))
    driver = make_driver("mock", config, policy.streams, world=str(world.path), target_masks=policy.oracle)
    link = None
    samples, totals = [], {"episodes": 0, "steps": 0, "deadline_misses": 0, "safety_stops": {}, "outcomes": {}}
    began = time.monotonic()
    try:
        driver.connect()
        link = SimLink(driver.endpoint, robot)
        goal = tuple(link.info()["goal_pose"])
        policy.set_goal({v: f.image for v, f in driver.goal_frames().frames.items()}, world.prompt)
        startup_check(policy, driver, config, say)  # as lm-run: refuse a bundle too slow for the rate here
        starts = world.starts(goal)

        def sample() -> dict:
            entry = {"elapsed_s": round(time.monotonic() - began, 1), "episodes": totals["episodes"], **process_sample()}
            mock = getattr(getattr(driver, "process", None), "process", None)  # MockRobot -> its Popen
            if mock is not None and mock.poll() is None:
                entry["mock_rss_mb"] = process_sample(mock.pid)["rss_mb"]
            return entry

        samples.append(sample())
        while time.monotonic() - began < args.minutes * 60:
            record = run_episode(policy, driver, link, config, starts[totals["episodes"] % len(starts)], goal)
            totals["episodes"] += 1
            totals["steps"] += record.steps
            totals["deadline_misses"] += record.safety_stops.get("over_budget", 0)
            for reason, count in record.safety_stops.items():
                totals["safety_stops"][reason] = totals["safety_stops"].get(reason, 0) + count
            totals["outcomes"][record.outcome] = totals["outcomes"].get(record.outcome, 0) + 1
            samples.append(sample())
            if totals["episodes"] % 10 == 0:
                say(f"{totals['episodes']} episodes, {totals['steps']} steps, rss {samples[-1]['rss_mb']:.0f} MB, "
                    f"{samples[-1]['fds']} fds, {time.monotonic() - began:.0f} s")
    finally:
        driver.stop()
        driver.close()
        if link is not None:
            link.close()
    warm, last = samples[min(1, len(samples) - 1)], samples[-1]
    growth = last["rss_mb"] - warm["rss_mb"]
    leaks = [f"resident memory grew {growth:.1f} MB (limit {args.max_growth_mb:g})"] if growth > args.max_growth_mb else []
    leaks += [f"{key} grew from {warm[key]} to {last[key]}" for key in ("fds", "threads") if last[key] > warm[key]]
    result = {"minutes": (time.monotonic() - began) / 60, "model": args.model or "built-in", "world": world.name,
              **totals, "first": samples[0], "warm": warm, "last": last, "leaks": leaks, "samples": samples}
    print(f"soak: {result['minutes']:.1f} min, {totals['episodes']} episodes, {totals['steps']} steps, "
          f"{totals['deadline_misses']} deadline misses, safety stops {totals['safety_stops'] or 'none'}, "
          f"outcomes {totals['outcomes']}")
    for name, entry in (("start", samples[0]), ("after episode 1", warm), ("end", last)):
        print(f"  {name:16s} rss {entry['rss_mb']:7.1f} MB  fds {entry['fds']:4d}  threads {entry['threads']:3d}"
              + (f"  mock rss {entry['mock_rss_mb']:7.1f} MB" if "mock_rss_mb" in entry else ""))
    print("  leaks: " + ("; ".join(leaks) if leaks else "none"))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 1 if leaks else 0


if __name__ == "__main__":
    raise SystemExit(main())
