"""``lm-run``: run a model bundle in the fixed-rate control loop and report its latency.

    lm-run --mock [--world W] [--start R,A,O] [--episodes N] [--plot FILE.png] [--model BUNDLE]
    lm-run --robot spot --hostname HOST --goal DIR [--model BUNDLE]
    lm-run --robot spot --hostname HOST --record-goal DIR

``--mock`` starts ``lm-mock-robot`` (or uses one given by ``--connect``) and drives it over
Zenoh on loopback: by default the shipped object-centric bundle, one episode in MAP 5 from a start
with the chair behind the robot, and a line saying how it ended; ``--robot spot`` drives a Spot
through bosdyn-client. Every exit path sends a zero-velocity command first.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from configs import default_config_path
from configs.errors import UserError, add_debug_flag, doing, run_reporting_errors
from configs.loader import check_output_file, int_in, load_config
from drivers.base import VIEWS, DriverError
from drivers.mock import MockFailed, start_overrides

if TYPE_CHECKING:  # the runtime's modules load when a command needs them
    from runtime.int8_kernels import Routing
    from runtime.settings import InferenceConfig

log = logging.getLogger("lm-run")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lm-run", description="Run a lastmeter model bundle on a robot.")
    target = parser.add_mutually_exclusive_group(required=True)
    target.add_argument("--mock", action="store_true", help="drive the mock robot over Zenoh")
    target.add_argument("--robot", choices=["spot"], help="drive a real robot")
    parser.add_argument("--model", metavar="BUNDLE",
                        help="bundle directory from lm-export, or builtin:object-centric (the default with --mock: "
                             "trained, shipped) or builtin:resnet18-random (untrained, for latency work)")
    parser.add_argument("--connect", metavar="ENDPOINT", action="append",
                        help="with --mock: use a running lm-mock-robot at ENDPOINT (repeatable)")
    parser.add_argument("--goal", metavar="DIR", help="goal views as images named by view (default with --mock: rendered by the mock)")
    parser.add_argument("--prompt", help="text naming the target object (used by Grounded SAM2 bundles)")
    parser.add_argument("--record-goal", metavar="DIR", help="save the current views as a goal set in DIR, then exit")
    mock = parser.add_argument_group("the mock (with --mock, when lm-run starts it)")
    mock.add_argument("--world", help="map1 ... map5, random:SEED or a world YAML file (mock.world; default MAP 5: a new chair in a new room)")
    mock.add_argument("--start", metavar="R,A,O", help="the first episode's start around the goal pose: R m, approach "
                      "A deg from the target's front, heading O deg from the goal's (mock.start); every episode starts there")
    mock.add_argument("--episodes", type=int_in(1, 10_000), default=1,
                      help="episodes to run, the later ones from the world's other starts with the target beside or "
                           "behind the robot (default 1)")
    mock.add_argument("--plot", metavar="FILE.png", help="draw every episode's path over the room's plan")
    spot = parser.add_argument_group("Spot (with --robot spot)")
    spot.add_argument("--hostname", help="robot hostname or IP (spot.hostname)")
    spot.add_argument("--port", type=int, help="secure-channel port, for a robot behind a forwarded port (spot.port)")
    spot.add_argument("--cert", help="robot CA certificate file (spot.cert)")
    spot.add_argument("--take-lease", action="store_true", help="take the lease by force instead of acquiring it")
    spot.add_argument("--no-estop", action="store_true",
                      help="do not register our own e-stop endpoint (another one must hold the robot)")
    parser.add_argument("--steps", type=int, help="steps to run (loop.max_steps; --mock default: mock.default_steps)")
    parser.add_argument("--rate", type=float, help="control rate in Hz (loop.rate_hz)")
    parser.add_argument("--budget-ms", type=float, help="latency budget per step in ms (loop.budget_ms)")
    parser.add_argument("--config", metavar="FILE", help="YAML file layered over configs/runtime.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set safety.max_frame_age_s=0.3")
    parser.add_argument("--report", metavar="FILE", help="write the latency report as JSON")
    parser.add_argument("--record", metavar="FILE", help="record the run as MCAP (views, decisions, commands, latencies, safety)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    add_debug_flag(parser)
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
    if args.start is not None:
        overrides += start_overrides(args.start)
    config = load_config(RuntimeConfig, default_config_path("runtime"), args.config, overrides)
    if args.mock and args.steps is None and config.loop.max_steps == 0:
        config = dataclasses.replace(config, loop=dataclasses.replace(config.loop, max_steps=config.mock.default_steps))
    return config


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


def _say(args: argparse.Namespace):
    return (lambda text: None) if args.quiet else (lambda text: print(f"lm-run: {text}", file=sys.stderr))


def load_policy(args: argparse.Namespace, config, say):
    """The bundle ``--model`` names (or the built-in one), opened by its kind (runtime/bundles.py),
    with the start-up lines that say what was loaded."""
    from runtime.bundles import bundle_kind, open_policy
    from runtime.default_model import resolve_model

    model = resolve_model(args.model, log=say)
    policy = open_policy(model, config)
    kind = bundle_kind(policy.manifest)
    if kind == "geometry":
        masks = (f"the bundle's segmenter ({', '.join(policy.segmenter.categories)})" if policy.segmenter is not None
                 else "the simulator (grounding.source=oracle)")
        say(f"loaded {model} (object geometry, {policy.spec.size} features a side, masks from {masks}) on {policy.provider}")
        return model, policy
    if kind == "grounded":
        say(f"loaded {model} (Grounded SAM2, {policy.manifest.attention} attention) on {policy.providers['detector']}")
        return model, policy
    say(f"loaded {model} ({policy.manifest.encoder}-{policy.manifest.attention}, "
        f"{policy.image_size[0]}x{policy.image_size[1]}, {policy.manifest.precision}, "
        f"{'step + goal graphs' if policy.step_graph else 'encoder + head graphs'}) on {policy.provider}")
    note = policy.manifest.precision_note(fallback_open=bool(policy.fallback_margin))
    if note:
        say(note)
    for graph, routing in policy.int8_routing.items():
        say(kernel_note(graph, routing, config.inference))
    return model, policy


def kernel_note(graph: str, routing: Routing, inference: InferenceConfig) -> str:
    """The start-up line that says which of onnxruntime's int8 kernels a graph's convolutions run on."""
    parts = []
    if routing.routed or routing.kept:
        parts.append(f"{routing.routed} int8 convolutions on onnxruntime's QGEMM kernel, {routing.kept} on its "
                     f"indirect kernel (inference.int8_conv={inference.int8_conv})")
    if routing.exact:
        parts.append(f"{routing.exact} with an offset input on its exact uint8 x uint8 kernel, because this CPU's "
                     f"uint8 x int8 sums saturate there (inference.int8_saturation_guard={inference.int8_saturation_guard})")
    return f"{graph}: " + "; ".join(parts)


def prompt_credentials() -> tuple[str, str] | None:
    """Ask for the robot's credentials, but only on a terminal (never in scripts or CI)."""
    import getpass

    if not sys.stdin.isatty():
        return None
    try:
        return input("Spot username: "), getpass.getpass("Spot password: ")
    except EOFError:
        return None  # input ended at the prompt: the driver names the environment variables to set


def with_spot_args(args: argparse.Namespace, config):
    """``config`` with ``--hostname``, ``--port``, ``--cert``, ``--take-lease`` and ``--no-estop`` in its ``spot`` section."""
    spot = config.spot
    changes = {"hostname": args.hostname or spot.hostname, "port": args.port if args.port is not None else spot.port,
               "cert": args.cert or spot.cert}
    if args.take_lease:
        changes["take_lease"] = True
    if args.no_estop:
        changes["use_estop"] = False
    try:
        spot = dataclasses.replace(spot, **changes)
    except ValueError as exc:
        raise UserError(f"{exc} (from --hostname, --port or --cert)") from None
    if spot.cert and not Path(spot.cert).is_file():
        raise UserError(f"spot.cert {spot.cert!r} is not a file: pass the robot's CA certificate with --cert FILE")
    return dataclasses.replace(config, spot=spot)


def record_goal(args: argparse.Namespace, config) -> int:
    """Save the robot's current views as a goal set: park it at the manipulation-ready pose first."""
    from drivers.factory import make_driver
    from runtime.goal import save_goal_dir

    say = _say(args)
    if args.mock and not args.connect:
        raise UserError("--record-goal with --mock needs a running lm-mock-robot: pass --connect ENDPOINT")
    # Cameras only on Spot: no e-stop, lease or power, so it works while the tablet drives the robot.
    driver = make_driver("mock" if args.mock else args.robot, with_spot_args(args, config), VIEWS,
                         connect=tuple(args.connect or ()), connect_timeout_s=config.connect_timeout_s,
                         credentials=prompt_credentials, say=say, cameras_only=True)
    try:
        driver.connect()
        if not driver.wait_for_frames(config.connect_timeout_s):
            raise UserError("not every camera delivered a frame: check the robot's cameras")
        frames = driver.latest_frames()
        path = save_goal_dir({view: frame.image for view, frame in frames.frames.items()}, args.record_goal)
    finally:
        driver.close()
    say(f"saved the goal views {', '.join(sorted(frames.frames))} to {path}: use them with --goal {path}")
    return 0


def startup_check(policy, driver, config, say, adapt_headroom: float = 0.0):
    """Time a few steps on the robot's first frames; refuse a bundle too slow for the configured rate.

    With ``adapt_headroom`` (``lm-run --mock``'s ``mock.adapt_headroom``; the budget one period)
    a rate at which the median step takes more than that share of the period is lowered to one
    where it does not, and said. Returns the check and the rate to run at (None: the configured one)."""
    from runtime.holdable import adapted_rate, check_rate, require_holdable, time_steps

    if not config.loop.startup_check_steps:
        return None, None
    frames = driver.latest_frames()
    if set(frames.frames) < set(policy.streams):
        say("no start-up timing: not every camera has sent a frame yet")
        return None, None
    images = {view: frame.image for view, frame in frames.frames.items()}
    check = check_rate(time_steps(policy, images, config.loop.startup_check_steps, config.loop.period_s), config.loop)
    # One line says the rate the run will use and why, once it is decided.
    measured = f"a step takes {check.median_ms:.0f} ms here (median of {check.steps})"
    rate = None if config.loop.budget_ms else adapted_rate(check, config.action, adapt_headroom)
    if rate is not None:
        say(f"{measured}; --mock: {check.rate_hz:g} Hz is too fast for this machine (the mock renders on its cores "
            f"too): running at {rate:g} Hz instead (a --rate of your own is kept; mock.adapt_headroom=0 never lowers it)")
        return check, rate
    try:
        require_holdable(check, config.action, ", ".join(sorted(set(policy.providers.values()))))
    except UserError:
        say(measured)  # what the check measured, before the refusal says why
        raise
    say(f"{measured}: with {check.headroom:.0%} of the budget for it this bundle can hold {check.safe_rate_hz:g} Hz, "
        f"running at {check.rate_hz:g} Hz")
    return check, None


def check_mock_flags(args: argparse.Namespace) -> None:
    """The mock's own flags need a mock that lm-run starts; refuse them elsewhere in one line."""
    given = [flag for flag, value in (("--world", args.world), ("--start", args.start), ("--plot", args.plot),
                                      ("--episodes", args.episodes if args.episodes != 1 else None)) if value]
    if given and not args.mock:
        raise UserError(f"{', '.join(given)} choose what the mock simulates: use them with --mock")
    if given and args.connect:
        raise UserError(f"{', '.join(given)} apply to a mock that lm-run starts: drop --connect, or pass them to "
                        "the lm-mock-robot you started")


def outcome_line(number: int, outcome: dict, result) -> str:
    """How one mock episode ended, in one line: reached or not, the pose error, both criteria, the time."""
    strict_m, strict_deg = outcome["strict_limits"]
    relaxed_m, relaxed_deg = outcome["relaxed_limits"]
    reached = outcome["relaxed"] and result.outcome == "reached"
    verdict = (f"reached the {outcome.get('target') or 'target'}" if reached else
               "stopped, but not at the goal pose" if result.outcome == "reached" else
               f"{result.outcome} ({result.reason})" if result.reason else result.outcome)
    return (f"episode {number} in {outcome['world']} from {outcome['start']['label']}: {verdict}: "
            f"{outcome['translation_m']:.2f} m and {abs(outcome['rotation_deg']):.1f} deg from the goal pose; "
            f"strict ({strict_m * 100:g} cm, {strict_deg:g} deg) {'yes' if outcome['strict'] else 'no'}, "
            f"relaxed ({relaxed_m * 100:g} cm, {relaxed_deg:g} deg) {'yes' if outcome['relaxed'] else 'no'}; "
            f"{result.step_count} steps in {result.duration_s:.1f} s, {outcome['path_m']:.1f} m driven")


def run(args: argparse.Namespace, config, began: float | None = None) -> int:
    """``began``: when the command started (time.monotonic()), for the first motion's line."""
    from drivers.factory import make_driver
    from drivers.mock import MockRobot
    from runtime.bundles import bundle_kind
    from runtime.goal import load_goal_dir
    from runtime.loop import ControlLoop
    from runtime.report import build_report, fallback_counts, format_report, merge_results, write_report

    began = time.monotonic() if began is None else began
    say = _say(args)
    check_mock_flags(args)
    for path, flag in ((args.report, "--report"), (args.record, "--record"), (args.plot, "--plot")):
        if path:
            check_output_file(path, flag)  # before anything connects or moves
    if not args.mock and not args.model:
        raise UserError(f"--robot {args.robot} needs --model BUNDLE: the shipped bundle was trained on the mock's "
                        "cameras, not Spot's (pass --model builtin:object-centric to drive a robot with it anyway, "
                        "for a bring-up test)")
    with doing(f"loading the bundle {args.model or 'built in'}"):
        model, policy = load_policy(args, config, say)
    with doing(f"reading the goal directory {args.goal}"):
        goal = load_goal_dir(args.goal, policy.streams) if args.goal else None  # every input before any driver
    if not args.mock:
        if policy.oracle:
            raise UserError("grounding.source=oracle needs a simulator's target masks: use it with --mock or lm-eval")
        if not args.goal:
            raise UserError("--robot spot needs --goal DIR (record one with --record-goal DIR at the goal pose)")
    mock_args = (["--plot", str(Path(args.plot).resolve())] if args.plot else []) + (["--one-start"] if args.start else [])
    driver = make_driver("mock" if args.mock else args.robot, with_spot_args(args, config), policy.streams,
                         connect=tuple(args.connect or ()), world=args.world, target_masks=policy.oracle,
                         credentials=prompt_credentials, say=say, loop_period_s=config.loop.period_s,
                         mock_args=tuple(mock_args))
    episodes = isinstance(driver, MockRobot)  # a mock lm-run started: it knows the world, the goal, the score
    bundle_is_geometry = bundle_kind(policy.manifest) == "geometry"
    loop = None
    recorder = None
    previous = {}
    stopping: list[str] = []
    results = []
    first_motion: list[float] = []

    def on_signal(signum, _frame):
        stopping.append(signal.Signals(signum).name)
        if loop is not None:
            loop.request_stop(signal.Signals(signum).name)
        else:
            raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
        driver.connect()
        say(f"connected to {driver}")
        if not driver.wait_for_frames(config.connect_timeout_s):
            say("not every camera has sent a frame yet: the loop starts, and holds the robot until they do")
        if not args.mock and bundle_is_geometry:
            from runtime.spot_rig import apply_robot_calibration

            apply_robot_calibration(policy, driver, config, say)
        outcome = driver.episode() if episodes else None
        if goal is None:
            frames = driver.goal_frames()
            if frames is None or set(frames.frames) < set(policy.streams):
                raise UserError("the robot provided no goal views: pass --goal DIR")
            goal = {view: frame.image for view, frame in frames.frames.items()}
        prompt = args.prompt or (outcome.get("target") if outcome else None)
        policy.set_goal(goal, prompt)
        rate_chosen = args.rate is not None or any(o.startswith("loop.rate_hz=") for o in args.overrides)
        rate_check, rate = startup_check(policy, driver, config, say,
                                         adapt_headroom=config.mock.adapt_headroom if args.mock and not rate_chosen else 0.0)
        if rate is not None:
            config = dataclasses.replace(config, loop=dataclasses.replace(config.loop, rate_hz=rate))
        policy.reset_counts()
        if args.record:
            from runtime.recording import EpisodeRecorder

            recorder = EpisodeRecorder(args.record, metadata={"model": str(model), "robot": "mock" if args.mock else "spot",
                                                              "prompt": prompt or ""})
            recorder.views("goal", goal, time.time())
        progress = ProgressLine(args.quiet)

        def on_step(record) -> None:
            if not first_motion and record.command is not None and not record.command.is_zero:
                first_motion.append(time.monotonic() - began)
                say(f"first motion {first_motion[0]:.1f} s after the command")
            progress(record)

        for number in range(args.episodes if episodes else 1):
            if number:
                driver.start_episode(number, config.connect_timeout_s)
                policy.restart()
            loop = ControlLoop(policy, driver, config, on_step=on_step, recorder=recorder)
            result = loop.run()
            progress.done()
            results.append(result)
            if episodes:
                driver.stop()
                time.sleep(config.action.ttl_s)  # the last command runs out its TTL before the pose is scored
                print(outcome_line(number + 1, driver.episode(), result), flush=True)
            if stopping or (result.outcome == "aborted" and not episodes):
                break
    finally:
        driver.stop()
        driver.close()
        if recorder is not None:
            recorder.close()
            say(f"recorded {args.record}")
        if args.plot and Path(args.plot).is_file():
            say(f"plotted the path{'s' if len(results) > 1 else ''} in {args.plot}")
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    result = merge_results(results)
    report = build_report(result, str(model), policy.providers, {
        "robot": "mock" if args.mock else "spot", "rate_hz": config.loop.rate_hz, "budget_ms": config.loop.budget_s * 1e3,
        "startup_check": rate_check.to_dict() if rate_check else None,
        "fallback": fallback_counts(policy), "first_motion_s": first_motion[0] if first_motion else None})
    print(format_report(report))
    if args.report:
        write_report(report, args.report)
    if result.outcome == "aborted":
        return 130 if result.reason.startswith("signal") else 1
    return 0


def main(argv: list[str] | None = None) -> int:
    began = time.monotonic()
    logging.basicConfig(level=logging.WARNING, format="lm-run: %(levelname)s: %(message)s")
    args = build_parser().parse_args(argv)

    def action() -> int:
        config = load_runtime_config(args)
        return record_goal(args, config) if args.record_goal else run(args, config, began)

    return run_reporting_errors("lm-run", action, {MockFailed: "", DriverError: "robot link: "}, debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
