"""``lm-bench``: one policy step four ways, side by side on the same frames, in one run.

    lm-bench [CKPT] [--sizes 224,448] [--frames DATA] [--steps 20] [--json lm-bench.json]

(a) the thesis authors' way: torch eager, goal views re-encoded every step, frames resized to
    640x480 and then the encoder's own transform (resize to 256/224 of the input, centre crop);
(b) torch eager with the goal encoded once (the reference the bundles must act like);
(c) the bundle in fp32 and (d) in int8 (static QDQ calibrated on half the frame sets, timed and
    checked on the other half; rendered, the calibrating half is of a training world, map1, and the
    stepped half of ``--world``), with onnxruntime, as ``lm-run`` steps it (preprocessing included):
    its step graph with the goal state, and as (c2) and (d2) its encoder and head graphs in turn;
    (d3) the int8 bundle without its fp32 fallback for near ties (the share of samples it took is noted).
Then (c), (d) and (d3) each step alone, ``--steady`` consecutive steps paced at the runtime loop's
rate, as lm-run steps one policy: the p99 a latency budget has to hold, with no other way's
sessions between its steps.
Each at every input size. Where onnxruntime has the CUDA or TensorRT provider, (c) and (d) run on
each of them too, with (e) an fp16 bundle; where it has OpenVINO (the onnxruntime-openvino build),
(c) and (d) run on it too.
Without a checkpoint it measures builtin:resnet18-random (random ResNet18-uni).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from export.settings import CALIBRATION_METHODS, WEIGHT_ROUNDINGS, QuantizationConfig
from configs.errors import UserError, add_debug_flag, run_reporting_errors

AUTHORS_FRAME = (480, 640)  # height, width: the authors resize every camera frame to 640x480


@dataclass
class Row:
    """One way of stepping the policy at one input size."""

    size: int
    key: str
    name: str
    provider: str
    median_ms: float | None = None
    p99_ms: float | None = None
    speedup_vs_a: float | None = None
    agreement_with_b: dict[str, float] = field(default_factory=dict)
    # An int8 bundle with an fp32 fallback: the share of the checked samples it stepped in fp32.
    fallback_rate: float | None = None
    # The same bundle alone in a paced loop (``time_steady``): median, p99, share of steps in fp32.
    steady_median_ms: float | None = None
    steady_p99_ms: float | None = None
    steady_fallback_rate: float | None = None
    note: str = ""


def approach_poses(starts: list, goal: tuple[float, float, float], count: int) -> list[tuple[float, float, float]]:
    """``count`` robot poses: the balanced starts, then poses on the way from them to the goal.

    A closed-loop episode spends most of its steps between its start and the goal, so where more
    frame sets are asked for than there are starts, the rest lie on the straight line from a start
    (taken in turn) to the goal, at golden-ratio fractions of the way, heading turned as far.
    """
    from export.calibration import GOLDEN
    from sim.world import spread

    if count <= len(starts):
        return [start.pose for start in spread(starts, count)]
    poses = [start.pose for start in starts]
    gx, gy, gyaw = goal
    for k in range(count - len(starts)):
        x, y, yaw = starts[k % len(starts)].pose
        f = ((k + 1) * GOLDEN) % 1.0
        turn = math.atan2(math.sin(gyaw - yaw), math.cos(gyaw - yaw))
        poses.append((x + f * (gx - x), y + f * (gy - y), yaw + f * turn))
    return poses


def render_samples(world_name: str, count: int, views: tuple[str, ...]) -> tuple[list, str]:
    """Camera-sized frames of the mock world at its own grid's starts (MAP 1: train, the others: test)
    and on the way to the goal, with the goal's views."""
    from sim.scene import SceneRenderer
    from sim.world import load_world

    world = load_world(world_name)
    placed = {world.target_body: world.target_pose} if world.target_pose else None
    renderer = SceneRenderer(world.scene, AUTHORS_FRAME, views, body_poses=placed, target_body=world.target_body)
    try:
        goal_pose = world.goal_pose(renderer.body_pose(world.target_body))
        goal = renderer.render(*goal_pose)
        starts, grid = world.starts(goal_pose), world.starts_grid
        poses = approach_poses(starts, goal_pose, count)
        where = f"{grid} starts" if len(poses) <= len(starts) else f"{len(starts)} {grid} starts and on the way to the goal"
        return [(renderer.render(*pose), goal) for pose in poses], f"{len(poses)} renders of {world.name} ({where})"
    finally:
        renderer.close()


def bench_frames(frames: str | None, world: str, calibration_world: str, count: int,
                 views: tuple[str, ...]) -> tuple[list, list, str]:
    """(calibration, stepped, where they came from). A recording's or folder's frame sets alternate
    between the two; renders come from two worlds: int8 calibrates on ``calibration_world``, a
    training world, and is stepped on ``world``, so no activation statistics come from a world held
    out for evaluation (``sim.world.EVALUATION_WORLDS``)."""
    if frames:
        from export.calibration import load_samples

        loaded, source = load_samples(frames, views, count)
        return loaded[0::2], loaded[1::2], source
    calibration, calibrated_on = calibration_renders(calibration_world, (count + 1) // 2, views)
    stepped, stepped_on = render_samples(world, count // 2, views)
    return calibration, stepped, f"{calibrated_on} to calibrate, {stepped_on} to step"


def calibration_renders(world_name: str, count: int, views: tuple[str, ...]) -> tuple[list, str]:
    """``render_samples`` of a training world; an evaluation world is refused (held out from statistics)."""
    from sim.world import EVALUATION_WORLDS, load_world

    if load_world(world_name).path.stem in EVALUATION_WORLDS:
        raise UserError(f"--calibration-world {world_name} is an evaluation world, held out from calibration "
                        "statistics: calibrate on map1 (the default) or give --frames of your own robot")
    return render_samples(world_name, count, views)


def authors_views(images: dict[str, np.ndarray], views: tuple[str, ...], side: int):
    """The authors' preprocessing: 640x480, resize the short side to side*256/224, centre crop, [0, 1]."""
    import cv2
    import torch
    import torch.nn.functional as F

    short = round(side * 256 / 224)
    out = []
    for view in views:
        frame = cv2.resize(images[view], AUTHORS_FRAME[::-1], interpolation=cv2.INTER_LINEAR)
        tensor = torch.from_numpy(frame).permute(2, 0, 1).unsqueeze(0).float().div(255)
        height, width = short, round(short * AUTHORS_FRAME[1] / AUTHORS_FRAME[0])
        tensor = F.interpolate(tensor, size=(height, width), mode="bilinear", antialias=True, align_corners=False)
        top, left = (height - side) // 2, (width - side) // 2
        out.append(tensor[:, :, top:top + side, left:left + side])
    return torch.cat(out).unsqueeze(0)  # (1, V, 3, side, side)


def time_interleaved(steps: dict[str, Callable[[int], Any]], count: int, warmup: int, timed: int,
                     rounds: int) -> dict[str, np.ndarray]:
    """Milliseconds of ``timed`` calls of every way in ``steps``, cycling over ``count`` samples.

    The timed calls are taken in ``rounds`` rounds that visit the ways in turn, so a shared
    machine that slows down or speeds up mid-run moves every way alike and the ratios hold. Each
    way first gets ``warmup`` untimed calls, and one more at the start of every round (the others
    have just had the caches).
    """
    for step in steps.values():
        for k in range(warmup):
            step(k % count)
    times: dict[str, list[float]] = {key: [] for key in steps}
    per_round = -(-timed // rounds)
    for _ in range(rounds):
        for key, step in steps.items():
            done = len(times[key])
            step(done % count)
            for k in range(done, min(done + per_round, timed)):
                start = time.perf_counter()
                step(k % count)
                times[key].append((time.perf_counter() - start) * 1e3)
    return {key: np.asarray(values) for key, values in times.items()}


def time_steady(step: Callable[[int], Any], count: int, warmup: int, timed: int, rate_hz: float,
                clock: Callable[[], float] = time.perf_counter,
                sleep: Callable[[float], None] = time.sleep) -> np.ndarray:
    """Milliseconds of ``timed`` consecutive calls of one way, cycling over ``count`` samples and
    paced at ``rate_hz`` (0: back to back), as a robot's loop steps its one policy.

    A step that overruns its period starts the next at once, without catching up in a burst, as
    the runtime's loop does. ``warmup`` untimed calls come first.
    """
    for k in range(warmup):
        step(k % count)
    period = 1.0 / rate_hz if rate_hz else 0.0
    times = []
    tick = clock()
    for k in range(timed):
        start = clock()
        step(k % count)
        end = clock()
        times.append((end - start) * 1e3)
        if period:
            tick = max(tick + period, end)
            if tick > end:
                sleep(tick - end)
    return np.asarray(times)


def agreement(classes: list[tuple[int, ...]], reference: list[tuple[int, ...]]) -> dict[str, float]:
    got, ref = np.asarray(classes), np.asarray(reference)
    same = got == ref
    return {**{head: float(same[:, i].mean()) for i, head in enumerate(("x", "y", "yaw"))},
            "all_three": float(same.all(axis=1).mean())}


class TorchSteps:
    """(a) and (b): the PyTorch policy stepped the authors' way and with the goal cached."""

    def __init__(self, policy, samples: list, side: int) -> None:
        import torch

        from export.graphs import EncoderGraph
        from runtime.preprocess import stack_views

        self.torch, self.policy, self.samples, self.side = torch, policy, samples, side
        self.views = tuple(policy.config.views)
        self.encoder = EncoderGraph(policy).eval()
        self.stack = lambda images: torch.from_numpy(stack_views(images, self.views, (side, side)))
        self._goal: tuple[int, Any] | None = None

    def authors(self, index: int) -> tuple[int, ...]:
        current, goal = self.samples[index]
        with self.torch.inference_mode():
            logits = self.policy(authors_views(current, self.views, self.side), authors_views(goal, self.views, self.side))
        return tuple(int(c) for c in logits[0].argmax(-1))

    def cached(self, index: int) -> tuple[int, ...]:
        current, goal = self.samples[index]
        with self.torch.inference_mode():
            if self._goal is None or self._goal[0] != id(goal):
                self._goal = (id(goal), self.encoder(self.stack(goal)).unsqueeze(0))
            logits = self.policy.head(self.encoder(self.stack(current)).unsqueeze(0), self._goal[1])
        return tuple(int(c) for c in logits[0].argmax(-1))


class BundleSteps:
    """(c) and (d): a bundle stepped by the runtime's own ``Policy``, preprocessing included."""

    def __init__(self, bundle: Path, samples: list, inference, provider: str) -> None:
        from runtime.policy import Policy

        providers = (provider,) if provider == "CPUExecutionProvider" else (provider, "CPUExecutionProvider")
        self.policy = Policy.load(bundle, dataclasses.replace(inference, providers=providers))
        self.provider = self.policy.provider
        self.samples = samples
        self._goal: int | None = None

    def step(self, index: int) -> tuple[int, ...]:
        current, goal = self.samples[index]
        if self._goal != id(goal):
            self.policy.set_goal(goal)
            self._goal = id(goal)
        return self.policy.step(current).classes


def load_policy(checkpoint: str | None, side: int, resnet_weights: str | None, dinov2_dir: str | None):
    import torch

    from policy import PolicyConfig, build_policy
    from policy.checkpoint import load_checkpoint

    if checkpoint is None:
        from export.default_bundle import SEED

        torch.manual_seed(SEED)
        return build_policy(PolicyConfig(image_size=(side, side))).eval(), "builtin:resnet18-random (random ResNet18-uni)"
    policy, _ = load_checkpoint(checkpoint, resnet_weights=resnet_weights, dinov2_dir=dinov2_dir, image_size=(side, side))
    return policy.eval(), str(checkpoint)


def bench_size(args: argparse.Namespace, side: int, calibration: list, samples: list, work: Path,
               say: Callable[[str], None]) -> tuple[list[Row], dict[str, Any]]:
    import onnxruntime

    from export.bundle import export_bundle
    from export.calibration import prepare
    from export.quantize import gpu_providers
    from export.settings import ExportConfig, ParityConfig
    from runtime.sessions import OPENVINO

    policy, _ = load_policy(args.checkpoint, side, args.resnet_weights, args.dinov2_dir)
    if policy.encoder is None:
        raise UserError("lm-bench steps image encoders; a gsam2-head checkpoint has none: bench a ResNet18 or DINOv2 policy")
    views = tuple(policy.config.views)
    settings = ExportConfig(parity=ParityConfig(samples=2, threads=args.threads))
    say(f"{side}x{side}: exporting the fp32 and int8 bundles")
    export_bundle(policy, work / f"fp32-{side}", settings)
    # The bench measures an int8 bundle even where lm-export would refuse it, and says so: the
    # export's checks are recorded, not enforced, here.
    measured = dataclasses.replace(settings, quantization=QuantizationConfig(min_feature_cosine=1e-9,
                                                                             min_action_agreement=1e-9,
                                                                             max_fallback_rate=1.0, min_speedup=0.0,
                                                                             method=args.calibration_method,
                                                                             finetune_epochs=args.finetune_epochs,
                                                                             weight_rounding=args.weight_rounding,
                                                                             fp32_layers=args.fp32_layers,
                                                                             fallback_margin=args.fallback_margin))
    int8_dir, int8_error = work / f"int8-{side}", ""
    calibration_frames = prepare(calibration, views, (side, side), "calibration half")
    try:
        int8_report = export_bundle(policy, int8_dir, measured, precision="int8",
                                    calibration=calibration_frames)["quantization"]
    except UserError as exc:
        int8_report, int8_error = None, str(exc)
    int8_note = ""
    if int8_report is not None:
        int8_report = export_verdict(int8_report, settings.quantization)
        if not int8_report["passed"]:
            int8_note = f"lm-export would refuse it: {int8_report['failure']}"
    gpus = gpu_providers()
    fp16_dir, fp16_error = work / f"fp16-{side}", ""
    if gpus:
        try:
            export_bundle(policy, fp16_dir, settings, precision="fp16", calibration=calibration_frames)
        except UserError as exc:
            fp16_error = str(exc)

    torch_steps = TorchSteps(policy, samples, side)
    count = len(samples)
    reference = [torch_steps.cached(i) for i in range(count)]
    rows: list[Row] = []
    ways: dict[str, Callable[[int], tuple[int, ...]]] = {}  # the rows to time, by key
    checked: set[str] = set()
    fallbacks: dict[str, Any] = {}  # int8 rows whose bundle steps its fp32 fallback on near ties
    steady: dict[str, BundleSteps] = {}  # the rows that also step alone in a paced loop

    def add(row: Row, step: Callable[[int], tuple[int, ...]], check: bool) -> None:
        rows.append(row)
        ways[row.key] = step
        if check:
            checked.add(row.key)

    def add_bundle(row: Row, steps: BundleSteps, alone: bool = True) -> None:
        add(row, steps.step, True)
        if steps.policy.fallback_margin:
            fallbacks[row.key] = steps.policy
        if alone:
            steady[row.key] = steps

    def layout(steps: BundleSteps) -> str:
        return "step + goal graphs" if steps.policy.step_graph else "encoder + head"

    add(Row(side, "a", "torch eager, goal re-encoded, authors' preprocessing", "torch CPU"), torch_steps.authors, True)
    add(Row(side, "b", "torch eager, goal cached", "torch CPU"), torch_steps.cached, False)
    openvino = [OPENVINO] if OPENVINO in onnxruntime.get_available_providers() else []
    for provider in ["CPUExecutionProvider"] + gpus + openvino:
        suffix = "" if provider == "CPUExecutionProvider" else f" [{provider.replace('ExecutionProvider', '')}]"
        bundles = [("c", "bundle fp32", work / f"fp32-{side}", "")]
        bundles.append(("d", "bundle int8", int8_dir, "" if int8_report is not None else int8_error))
        if provider in gpus:
            bundles.append(("e", "bundle fp16", fp16_dir, fp16_error))
        for key, name, bundle, error in bundles:
            if error:
                rows.append(Row(side, key + suffix, name, provider, note=f"not built: {error}"))
                continue
            steps = BundleSteps(bundle, samples, args.inference, provider)
            add_bundle(Row(side, key + suffix, f"{name}, {layout(steps)}", steps.provider,
                           note=int8_note if key == "d" else ""), steps)
            variants = []
            if steps.policy.step_graph:  # the same bundle the two-graph way, for the difference
                variants.append(("2", "", dataclasses.replace(args.inference, step_graph=False)))
            if steps.policy.fallback_margin:  # and int8 alone, without its fp32 fallback
                variants.append(("3", ", no fp32 fallback", dataclasses.replace(args.inference, int8_fallback=False)))
            for tag, what, inference in variants:
                other = BundleSteps(bundle, samples, inference, provider)
                add_bundle(Row(side, f"{key}{tag}{suffix}", f"{name}, {layout(other)}{what}", other.provider), other,
                           alone=tag == "3")  # the two-graph layout is a difference of layouts, not a loop
    say(f"{side}x{side}: timing ({', '.join(ways)}) in {args.rounds} alternating rounds of "
        f"{-(-args.steps // args.rounds)} steps each")
    times = time_interleaved(ways, count, args.warmup, args.steps, args.rounds)
    for row in rows:
        if row.key in times:
            row.median_ms, row.p99_ms = float(np.median(times[row.key])), float(np.percentile(times[row.key], 99))
        if row.key in checked:
            policy = fallbacks.get(row.key)
            if policy is not None:
                policy.reset_counts()
            row.agreement_with_b = agreement([ways[row.key](i) for i in range(count)], reference)
            if policy is not None:
                row.fallback_rate = policy.fallback_steps / max(1, policy.steps)
                row.note = "; ".join(filter(None, [row.note, f"fp32 fallback on {policy.fallback_steps} of "
                                                   f"{policy.steps} samples (margin {policy.fallback_margin:g})"]))
    if args.steady:
        say(f"{side}x{side}: stepping ({', '.join(steady)}) alone, {args.steady} steps each "
            + (f"paced at {args.steady_rate:g} Hz" if args.steady_rate else "back to back"))
    for row in rows:
        steps = steady.get(row.key)
        if not args.steady or steps is None:
            continue
        steps.policy.reset_counts()
        alone = time_steady(steps.step, count, args.warmup, args.steady, args.steady_rate)
        row.steady_median_ms, row.steady_p99_ms = float(np.median(alone)), float(np.percentile(alone, 99))
        if steps.policy.fallback_margin:
            row.steady_fallback_rate = steps.policy.fallback_steps / max(1, steps.policy.steps)
    baseline = rows[0].median_ms
    for row in rows:
        if row.median_ms:
            row.speedup_vs_a = baseline / row.median_ms
    # A floor only for a statically calibrated encoder: its convolutions are its int8 work (a
    # dynamic DINOv2 encoder's is in matrix products, which the count does not cover).
    floor = int8_floor(int8_dir, args.threads) if int8_report and int8_report.get("calibration_images") else None
    return rows, {"int8_checks": int8_report, "int8_error": int8_error, "floor": floor}


def int8_floor(bundle: Path, threads: int) -> dict[str, float]:
    """This CPU's floor for an int8 bundle's encoder (as ``bench.int8_profile`` gives it): the
    step's int8 multiply-accumulates over the CPU's measured uint8 x int8 rate, timed here."""
    from bench.int8_profile import int8_macs, int8_throughputs
    from runtime.manifest import verify_bundle

    manifest = verify_bundle(bundle)
    macs, _ = int8_macs(bundle / manifest.graphs["encoder"].file, len(manifest.views), manifest.image_size)
    rate = max(int8_throughputs(threads=threads).values())
    return {"int8_macs": macs, "int8_macs_per_s": rate, "floor_ms": macs / rate * 1e3}


def format_floor(rows: list[Row], side: int, floor: dict[str, float]) -> str:
    """One line: the floor, how far the int8 step is from it, and the speed-up over (a) at it."""
    by_key = {row.key: row for row in rows if row.size == side}
    int8 = next((by_key[key] for key in ("d3", "d") if key in by_key and by_key[key].median_ms), None)
    line = (f"{side}x{side}: this CPU's int8 floor for the encoder is {floor['floor_ms']:.1f} ms "
            f"({floor['int8_macs'] / 1e9:.2f} G int8 multiply-accumulates a step at {floor['int8_macs_per_s'] / 1e9:.0f} G/s; "
            "python -m bench.int8_profile BUNDLE says where the time goes)")
    if int8 is not None:
        line += f"; ({int8.key}) steps at {int8.median_ms / floor['floor_ms']:.2f}x it"
    if "a" in by_key and by_key["a"].median_ms:
        line += f"; at the floor, with nothing else in it, a step would be {by_key['a'].median_ms / floor['floor_ms']:.1f}x (a)"
    return line


def export_verdict(report: dict[str, Any], required) -> dict[str, Any]:
    """``report`` judged by ``required`` (lm-export's quantization settings): would lm-export ship it?"""
    from export.quantize import PrecisionReport

    judged = dataclasses.replace(PrecisionReport.from_dict(report), min_feature_cosine_required=required.min_feature_cosine,
                                 min_agreement_required=required.min_action_agreement,
                                 max_fallback_rate_allowed=required.max_fallback_rate,
                                 min_speedup_required=required.min_speedup)
    return {**judged.to_dict(), "failure": judged.failure()}


def format_table(rows: list[Row]) -> str:
    keys = max([4] + [len(row.key) + 2 for row in rows])  # "(d [OpenVINO])" is wider than "(a)"
    lines = [f"{'size':>5} {'':{keys}} {'way':<55} {'provider':<26} {'median ms':>9} {'p99 ms':>8} {'vs (a)':>7} "
             f"{'fp32 steps':>10} {'agree x/y/yaw/all with (b)':>26}"]
    for row in rows:
        agree = "/".join(f"{row.agreement_with_b[k] * 100:.0f}" for k in ("x", "y", "yaw", "all_three")) \
            if row.agreement_with_b else "-"
        timing = (f"{row.median_ms:9.1f} {row.p99_ms:8.1f} {row.speedup_vs_a:6.1f}x" if row.median_ms is not None
                  else f"{'-':>9} {'-':>8} {'-':>7}")
        share = f"{row.fallback_rate:.1%}" if row.fallback_rate is not None else "-"
        lines.append(f"{row.size:>5} {'(' + row.key + ')':<{keys}} {row.name:<55} {row.provider:<26} {timing} "
                     f"{share:>10} {agree:>26}"
                     + (f"  {row.note}" if row.note else ""))
    return "\n".join(lines)


def format_steady(rows: list[Row], steps: int, rate_hz: float) -> str:
    """The paced loops' table: each bundle alone, the p99 over its own median."""
    pace = f"paced at {rate_hz:g} Hz" if rate_hz else "back to back"
    keys = max([4] + [len(row.key) + 2 for row in rows])
    lines = [f"one bundle at a time, {steps} consecutive steps {pace} (as lm-run steps it):",
             f"{'size':>5} {'':{keys}} {'median ms':>9} {'p99 ms':>8} {'p99/median':>10} {'fp32 steps':>10}"]
    for row in rows:
        if row.steady_median_ms is None:
            continue
        share = f"{row.steady_fallback_rate:.1%}" if row.steady_fallback_rate is not None else "-"
        lines.append(f"{row.size:>5} {'(' + row.key + ')':<{keys}} {row.steady_median_ms:9.1f} {row.steady_p99_ms:8.1f} "
                     f"{row.steady_p99_ms / row.steady_median_ms:9.2f}x {share:>10}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    quantization = QuantizationConfig()  # lm-export's defaults, which the int8 options start from
    parser = argparse.ArgumentParser(prog="lm-bench", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?", help="a lastmeter checkpoint (default: the built-in random ResNet18-uni)")
    parser.add_argument("--sizes", default="224,448", help="input sizes of the bundles, comma-separated (default 224,448)")
    parser.add_argument("--frames", metavar="DATA",
                        help="recorded episodes or a folder of images (default: renders of --calibration-world to "
                             "calibrate and of --world to step)")
    parser.add_argument("--world", default="map2", help="world rendered and stepped when no --frames are given "
                                                        "(default map2)")
    parser.add_argument("--calibration-world", default="map1",
                        help="training world rendered to calibrate int8 when no --frames are given (default map1; "
                             "an evaluation world is refused)")
    parser.add_argument("--samples", type=int, default=64,
                        help="frame sets: half calibrate int8, half are stepped (default 64); beyond a world's "
                             "starts, poses on the way to the goal")
    parser.add_argument("--calibration-method", choices=CALIBRATION_METHODS, default="minmax",
                        help="the int8 bundle's activation calibration (lm-export's quantization.method; default minmax)")
    parser.add_argument("--finetune-epochs", type=int, default=quantization.finetune_epochs, metavar="N",
                        help="the int8 weights' fine-tuning (lm-export's quantization.finetune_epochs; 0 = as "
                             f"rounded, for a head trained with lm-train --int8-noise; default "
                             f"{quantization.finetune_epochs})")
    parser.add_argument("--weight-rounding", choices=WEIGHT_ROUNDINGS, default=quantization.weight_rounding,
                        help="how the int8 weights are rounded: nearest, or learned per convolution on the "
                             f"calibration images (lm-export's quantization.weight_rounding; default "
                             f"{quantization.weight_rounding})")
    parser.add_argument("--fp32-layers", type=int, default=quantization.fp32_layers, metavar="N",
                        help="keep the int8 bundle's N most sensitive convolutions in fp32 (lm-export's "
                             f"quantization.fp32_layers; default {quantization.fp32_layers})")
    parser.add_argument("--fallback-margin", type=float, default=quantization.fallback_margin, metavar="M",
                        help="the int8 bundle steps fp32 where a head's two best logits are closer than M (lm-export's "
                             f"quantization.fallback_margin; 0 = int8 alone; default {quantization.fallback_margin})")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per way, after the warm-up (default 20)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed steps first (default 3)")
    parser.add_argument("--rounds", type=int, default=4,
                        help="the timed steps of all ways are taken in this many alternating rounds (default 4)")
    parser.add_argument("--steady", type=int, default=200, metavar="N",
                        help="then step (c), (d) and (d3) alone, N consecutive steps each (default 200; 0: not)")
    parser.add_argument("--steady-rate", type=float, metavar="HZ",
                        help="the pace of those steps (default: the runtime's loop.rate_hz; 0: back to back)")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch and onnxruntime threads (default: torch's, and inference.threads)")
    parser.add_argument("--config", metavar="FILE", help="runtime YAML over configs/runtime.yaml (its inference: section)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="runtime setting for the bundles' sessions, e.g. --set inference.spinning=true")
    parser.add_argument("--json", default="lm-bench.json", metavar="FILE", help="where the figures go (default lm-bench.json)")
    parser.add_argument("--work", metavar="DIR", help="keep the exported bundles here (default: a temporary directory)")
    parser.add_argument("--resnet-weights", metavar="PATH", help="torchvision resnet18 weights for a checkpoint without them")
    parser.add_argument("--dinov2-dir", metavar="PATH", help="local facebook/dinov2-small for a checkpoint without it")
    parser.add_argument("-q", "--quiet", action="store_true")
    add_debug_flag(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--sizes {args.sizes!r} is not a comma-separated list of sizes such as 224,448") from None
    if not sizes or min(sizes) < 32:
        raise UserError(f"--sizes {args.sizes!r}: every size must be at least 32")
    if args.steps < 20:
        raise UserError(f"--steps {args.steps}: a median and p99 need at least 20 timed steps")
    if not 1 <= args.rounds <= args.steps:
        raise UserError(f"--rounds {args.rounds}: between 1 and --steps ({args.steps})")
    if args.samples < 4:
        raise UserError(f"--samples {args.samples}: at least 4 (half calibrate, half are stepped)")
    if args.finetune_epochs < 0:
        raise UserError(f"--finetune-epochs {args.finetune_epochs}: 0 (weights as rounded) or more")
    if args.fp32_layers < 0:
        raise UserError(f"--fp32-layers {args.fp32_layers}: 0 (every convolution in int8) or more")
    if args.steady and args.steady < 20:
        raise UserError(f"--steady {args.steady}: 0 (no paced loops) or at least 20 steps for a p99")
    if args.steady_rate is not None and not 0 <= args.steady_rate <= 100:
        raise UserError(f"--steady-rate {args.steady_rate:g}: 0 (back to back) or a rate up to 100 Hz, such as 5")
    if not 0 <= args.fallback_margin < float("inf"):
        raise UserError(f"--fallback-margin {args.fallback_margin}: 0 (int8 alone) or a positive logit margin such as 0.1")
    say = (lambda text: None) if args.quiet else (lambda text: print(f"lm-bench: {text}", file=sys.stderr, flush=True))
    import onnxruntime
    import torch

    from configs import default_config_path
    from configs.loader import load_config
    from runtime.int8_kernels import cpu_flags
    from runtime.settings import RuntimeConfig

    runtime = load_config(RuntimeConfig, default_config_path("runtime"), args.config, args.overrides)
    inference = runtime.inference
    if args.steady_rate is None:
        args.steady_rate = runtime.loop.rate_hz
    if args.threads:
        torch.set_num_threads(args.threads)
        inference = dataclasses.replace(inference, threads=args.threads)
    args.inference = inference
    from policy import PolicyConfig

    views = tuple(PolicyConfig().views)
    calibration, samples, source = bench_frames(args.frames, args.world, args.calibration_world, args.samples, views)
    if len(calibration) + len(samples) < 4:
        raise UserError(f"{source} gave {len(calibration) + len(samples)} sample(s): lm-bench needs 4 at least")
    say(f"{source}: {len(calibration)} frame sets calibrate int8, {len(samples)} are stepped")
    rows, checks = [], {}
    with tempfile.TemporaryDirectory(prefix="lm-bench-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for side in sizes:
            size_rows, checks[side] = bench_size(args, side, calibration, samples, work, say)
            rows += size_rows
    print(format_table(rows))
    if args.steady:
        print()
        print(format_steady(rows, args.steady, args.steady_rate))
    floors = [format_floor(rows, side, checks[side]["floor"]) for side in sizes if checks[side]["floor"]]
    if floors:
        print()
        print("\n".join(floors))
    result = {
        "checkpoint": args.checkpoint or "builtin:resnet18-random (random ResNet18-uni)",
        "frames": source, "stepped_samples": len(samples), "steps": args.steps, "warmup": args.warmup,
        "rounds": args.rounds, "steady_steps": args.steady, "steady_rate_hz": args.steady_rate,
        "threads": args.threads or os.cpu_count(), "inference": dataclasses.asdict(inference),
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "system": platform.platform(),
                    # what sets the int8 floor: lent CPUs differ 5x in int8 rate by these
                    "int8_features": sorted(cpu_flags() & {"avx2", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8"})},
        "versions": {"torch": torch.__version__, "onnxruntime": onnxruntime.__version__},
        "gpu": torch.cuda.is_available() or any("CUDA" in p or "Tensorrt" in p
                                                for p in onnxruntime.get_available_providers()),
        "rows": [asdict(row) for row in rows], "int8": {str(k): v for k, v in checks.items()},
    }
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}" + ("" if result["gpu"] else "; no GPU provider on this machine: CPU rows only"))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("lm-bench", lambda: run(args), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
