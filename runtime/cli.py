"""``lm-run``: run a model bundle in the fixed-rate control loop and report its latency.

    lm-run --mock [--model BUNDLE] [--steps N] [--report out.json]

``--mock`` starts ``lm-mock-robot`` (or uses one given by ``--connect``) and drives it over
Zenoh on loopback. Every exit path sends a zero-velocity command first.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
from pathlib import Path

from configs import default_config_path
from drivers.base import DriverError
from runtime.config import load_config
from runtime.errors import UserError

log = logging.getLogger("lm-run")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lm-run", description="Run a lastmeter model bundle on a robot.")
    target = parser.add_mutually_exclusive_group(required=True)
    target.add_argument("--mock", action="store_true", help="drive the mock robot over Zenoh")
    target.add_argument("--robot", choices=["spot"], help="drive a real robot")
    parser.add_argument("--model", metavar="BUNDLE", help="bundle directory from lm-export (default: the built-in model)")
    parser.add_argument("--connect", metavar="ENDPOINT", action="append",
                        help="with --mock: use a running lm-mock-robot at ENDPOINT (repeatable)")
    parser.add_argument("--goal", metavar="DIR", help="goal views as images named by view (default with --mock: rendered by the mock)")
    parser.add_argument("--prompt", help="text naming the target object (used by Grounded SAM2 bundles)")
    parser.add_argument("--steps", type=int, help="steps to run (loop.max_steps; --mock default: mock.default_steps)")
    parser.add_argument("--rate", type=float, help="control rate in Hz (loop.rate_hz)")
    parser.add_argument("--budget-ms", type=float, help="latency budget per step in ms (loop.budget_ms)")
    parser.add_argument("--config", metavar="FILE", help="YAML file layered over configs/runtime.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set safety.max_frame_age_s=0.3")
    parser.add_argument("--report", metavar="FILE", help="write the latency report as JSON")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    return parser


def load_runtime_config(args: argparse.Namespace):
    from runtime.settings import RuntimeConfig

    overrides = list(args.overrides)
    if args.steps is not None:
        overrides.append(f"loop.max_steps={args.steps}")
    if args.rate is not None:
        overrides.append(f"loop.rate_hz={args.rate}")
    if args.budget_ms is not None:
        overrides.append(f"loop.budget_ms={args.budget_ms}")
    config = load_config(RuntimeConfig, default_config_path("runtime"), args.config, overrides)
    if args.mock and args.steps is None and config.loop.max_steps == 0:
        config = dataclasses.replace(config, loop=dataclasses.replace(config.loop, max_steps=config.mock.default_steps))
    return config


class MockFailed(Exception):
    """lm-mock-robot died before the run could start."""


class ProgressLine:
    """One status line on stderr, rewritten in place on a terminal, every few steps otherwise."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.tty = sys.stderr.isatty()

    def __call__(self, record) -> None:
        if self.quiet or (not self.tty and record.index % 25):
            return
        total = record.timings_ms.get("total", 0.0)
        infer = record.timings_ms.get("infer")
        action = "stop" if record.command is None or record.command.is_zero else (
            f"move {record.command.x:+.2f} {record.command.y:+.2f} {record.command.yaw:+.2f}")
        text = (f"step {record.index:4d}  total {total:6.1f} ms  infer {infer if infer is not None else 0:6.1f} ms  "
                f"{action}" + (f"  [{', '.join(record.reasons)}]" if record.reasons else ""))
        sys.stderr.write(("\r" + text.ljust(100)) if self.tty else text + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.tty and not self.quiet:
            sys.stderr.write("\n")


def run_mock(args: argparse.Namespace, config) -> int:
    from drivers.mock.launch import MockRobotProcess
    from drivers.zenoh_robot import ZenohRobot
    from runtime.default_model import default_bundle
    from runtime.goal import load_goal_dir
    from runtime.loop import ControlLoop
    from runtime.policy import Policy
    from runtime.report import build_report, format_report, write_report

    say = (lambda text: None) if args.quiet else (lambda text: print(f"lm-run: {text}", file=sys.stderr))
    model = Path(args.model) if args.model else default_bundle(log=say)
    policy = Policy.load(model, config.inference)
    say(f"loaded {model} ({policy.manifest.encoder}-{policy.manifest.attention}, "
        f"{policy.image_size[0]}x{policy.image_size[1]}) on {policy.providers['encoder']}")

    mock = None
    zenoh_config = config.zenoh
    if args.connect:
        zenoh_config = dataclasses.replace(zenoh_config, connect=tuple(args.connect))
    else:
        mock = MockRobotProcess(robot=zenoh_config.robot, rate_hz=config.mock.rate_hz,
                                image_size=config.mock.image_size, start_pose=config.mock.start_pose).start()
        zenoh_config = dataclasses.replace(zenoh_config, connect=(mock.endpoint,))
        say(f"started lm-mock-robot on {mock.endpoint}")
    driver = ZenohRobot(zenoh_config, policy.views, connect_timeout_s=config.mock.start_timeout_s)
    loop = None
    previous = {}

    def on_signal(signum, _frame):
        if loop is not None:
            loop.request_stop(signal.Signals(signum).name)
        else:
            raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
        try:
            driver.connect()
        except DriverError:
            if mock is not None and mock.failure():
                raise MockFailed(mock.failure()) from None
            raise
        say(f"connected to {driver}")
        if not driver.wait_for_frames(config.connect_timeout_s):
            say("not every camera has sent a frame yet: the loop starts, and holds the robot until they do")
        if args.goal:
            goal = load_goal_dir(args.goal, policy.views)
        else:
            frames = driver.goal_frames()
            if frames is None or set(frames.frames) < set(policy.views):
                raise UserError("the robot provided no goal views: pass --goal DIR")
            goal = {view: frame.image for view, frame in frames.frames.items()}
        policy.set_goal(goal, args.prompt)
        progress = ProgressLine(args.quiet)
        loop = ControlLoop(policy, driver, config, on_step=progress)
        result = loop.run()
        progress.done()
    finally:
        driver.stop()
        driver.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if mock is not None:
            mock.stop()
    report = build_report(result, str(model), policy.providers, {"robot": "mock", "rate_hz": config.loop.rate_hz,
                                                                 "budget_ms": config.loop.budget_s * 1e3})
    print(format_report(report))
    if args.report:
        write_report(report, args.report)
    if result.outcome == "aborted":
        return 130 if result.reason.startswith("signal") else 1
    return 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="lm-run: %(levelname)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        config = load_runtime_config(args)
        if args.robot == "spot":
            raise UserError("--robot spot needs the Spot driver, which is not in this build yet: use --mock")
        return run_mock(args, config)
    except UserError as exc:
        print(f"lm-run: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except DriverError as exc:
        print(f"lm-run: error: robot link: {exc}", file=sys.stderr)
        return 1
    except MockFailed as exc:
        print(f"lm-run: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("lm-run: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
