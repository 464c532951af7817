"""``python -m sim.segmenter_iou --model BUNDLE --world map2 map3 ...``: a segmenter's mask IoU.

Renders each world's four views at its goal pose and at every start of its grid (the 98 test
starts, as lm-eval drives from), runs the bundle's segmenter exactly as the runtime does
(``runtime.segmenter``, onnxruntime, the world's prompt) and compares its masks with the
simulator's segmentation of every chair (the target and the world's ``others``: the segmenter is a
category segmenter): IoU per view, and what the geometry features make of
each pose's four masks (``runtime.geometry``, after the tracker's one-frame choice): the fused
floor point's distance from the oracle's and the difference of their bearings. ``--by-chair
FIRST+COUNT``: the target's pixels found in held-out randomised worlds by chair kind instead. ``random`` renders held-out randomised worlds (seeds
that no training recipe uses) at random poses around their goals instead. Evaluation only: the
figures select nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from configs.errors import UserError, run_reporting_errors
from sim.spot_rig import SpotCameras

#: Seeds of the randomised worlds measured here; the training recipes use seeds below 3,000,000.
RANDOM_SEED_BASE = 3_000_000


def world_renders(name: str, size: tuple[int, int], random_worlds: int, seed: int, category: bool = True,
                  spot: SpotCameras | None = None):
    """(views (N, H, W, 3), masks (N, H, W), view names (N,), prompt) of one world: the masks of
    every chair (``category``), or of the target alone. With ``spot``, Spot's four views assembled
    from its body cameras as the driver assembles them (greyscale unless asked otherwise; the
    front view wider than the others, so lists of arrays instead of stacks)."""
    from sim.rig import MOCK_CAMERAS

    views = tuple(c.view for c in MOCK_CAMERAS)
    images, masks, names = [], [], []
    rig = spot.rig() if spot is not None else None

    def add(renderer, pose) -> None:
        if rig is not None:
            frames, target_masks = rig.views(renderer, *pose), rig.target_masks(renderer, *pose, category=category)
        else:
            frames, target_masks = renderer.render_with_masks(*pose, category=category)
        images.extend(frames[v] for v in views)
        masks.extend(target_masks[v] for v in views)
        names.extend(views)

    def stacked(prompt: str):
        return (images, masks, names, prompt) if rig is not None else (np.stack(images), np.stack(masks), names, prompt)

    if name == "random":
        from sim.procedural import RandomWorld, procedural_renderer
        from sim.spot_rig import spot_procedural_renderer

        renderer = procedural_renderer(size) if rig is None else spot_procedural_renderer(rig)
        rng = np.random.default_rng([seed, 31])
        for i in range(random_worlds):
            world = RandomWorld.sample(RANDOM_SEED_BASE + seed * 1000 + i)
            world.apply(renderer)
            for pose in goal_and_starts(world, rng, 1.0):
                add(renderer, pose)
        return stacked("chair")
    from sim.scene import SceneRenderer
    from sim.world import load_world

    world = load_world(name)
    placed = {world.target_body: world.target_pose} if world.target_pose else None
    if rig is not None:
        from sim.spot_rig import spot_world_renderer

        renderer = spot_world_renderer(rig, name)  # the process's, kept open
    else:
        renderer = SceneRenderer(world.scene, size, views, body_poses=placed, target_body=world.target_body,
                                 others=world.others)
    try:
        goal = world.goal_pose(renderer.body_pose(world.target_body))
        for pose in [goal] + [s.pose for s in world.starts(goal)]:
            add(renderer, pose)
    finally:
        if rig is None:
            renderer.close()
    return stacked(world.prompt)


def goal_and_starts(world, rng: np.random.Generator, radius_m: float) -> list[tuple[float, float, float]]:
    """A randomised world's goal pose and four random starts up to ``radius_m`` from it."""
    from sim.procedural import random_start

    return [world.goal_pose] + [random_start(world.goal_pose, rng, radius_m).pose for _ in range(4)]


def measure(bundle: Path, worlds: list[str], size: tuple[int, int], random_worlds: int, seed: int,
            threshold: float, min_pixels: int, spot: SpotCameras | None = None) -> list[dict]:
    from sim.metrics import mask_iou
    from sim.rig import mock_geometry_spec

    stage = open_stage(bundle, threshold, min_pixels)
    spec = spot.rig().spec if spot is not None else mock_geometry_spec()
    rows = []
    for name in worlds:
        began = time.monotonic()
        images, truth, views, prompt = world_renders(name, size, random_worlds, seed, spot=spot)
        stage.set_prompt(prompt)
        predicted = []
        for start in range(0, len(images), 4):  # four views a step, as the loop runs them
            chunk = {f"v{i}": images[start + i] for i in range(min(4, len(images) - start))}
            masks = stage.masks(chunk, list(chunk))
            predicted += [masks[v] if masks[v] is not None else np.zeros(truth[start + i].shape, bool)
                          for i, v in enumerate(chunk)]
        score = mask_iou(predicted, truth)
        score.update(feature_agreement(predicted, truth, views, spec))
        per_view = {v: mask_iou([p for p, n in zip(predicted, views) if n == v],
                                [t for t, n in zip(truth, views) if n == v])["mean_iou"]
                    for v in dict.fromkeys(views)}
        rows.append({"world": name, "prompt": prompt, **score, "per_view_mean_iou": per_view,
                     "seconds": time.monotonic() - began})
    return rows


#: Views counted by ``recall_by_chair``: the target shows at least this many pixels in them.
MIN_TARGET_PIXELS = 150
#: A view whose target pixels the segmenter covers less than this share of is missed.
MISSED_RECALL = 0.2


def recall_by_chair(bundle: Path, first: int, count: int, size: tuple[int, int], threshold: float,
                    min_pixels: int, zoom: int = 0, radius_m: float = 1.4) -> tuple[list[dict], dict]:
    """Randomised worlds ``first`` .. ``first + count - 1``, each at its goal and four random poses
    within ``radius_m`` of it: the share of the target's own pixels the segmenter covers in each view that
    shows it (``MIN_TARGET_PIXELS`` or more), by the target's kind of chair (on a pedestal, on four
    legs), and the views missed. A chair kind the segmenter misses more often shows here. With
    ``zoom``, also what the runtime's closer look (``SegmenterStage.closer_look``, each view's horizon
    band magnified) finds of the views missed, and, over the views that show no chair at all, how
    many get a mask at the input size and in a closer look (returned beside the rows)."""
    from runtime.geometry import horizon_row
    from sim.procedural import RandomWorld, procedural_renderer
    from sim.rig import MOCK_CAMERAS, mock_geometry_spec

    stage = open_stage(bundle, threshold, min_pixels)
    stage.set_prompt("chair")
    views = [c.view for c in MOCK_CAMERAS]
    spec = mock_geometry_spec()
    rows = {v: horizon_row(spec.camera(v), *size) for v in views}
    renderer = procedural_renderer(size)
    rng = np.random.default_rng([first, 37])
    found: dict[str, list[float]] = {"on a pedestal": [], "on four legs": []}
    recovered = {kind: 0 for kind in found}
    empty = {"views": 0, "false_at_input_size": 0, "false_in_closer_look": 0}
    for seed in range(first, first + count):
        world = RandomWorld.sample(seed)
        world.apply(renderer)
        kind = "on a pedestal" if world.on_pedestal else "on four legs"
        for pose in goal_and_starts(world, rng, radius_m):
            frames, target = renderer.render_with_masks(*pose, category=False)
            masks = stage.masks({v: frames[v] for v in views}, views)
            closer = stage.closer_look({v: frames[v] for v in views}, views, rows, zoom) if zoom else {}
            every = {v: renderer.target_mask(v, *pose, True) for v in views} if zoom else {}
            for v in views:
                pixels = int(target[v].sum())
                if pixels >= MIN_TARGET_PIXELS:
                    hit = masks[v] & target[v] if masks[v] is not None else np.zeros_like(target[v])
                    found[kind].append(float(hit.sum()) / pixels)
                    if zoom and found[kind][-1] < MISSED_RECALL and closer[v] is not None:
                        recovered[kind] += float((closer[v] & target[v]).sum()) / pixels >= MISSED_RECALL
                if zoom and not every[v].any():
                    empty["views"] += 1
                    empty["false_at_input_size"] += masks[v] is not None
                    empty["false_in_closer_look"] += closer[v] is not None
    return [{"chair": kind, "views": len(r), "mean_recall": float(np.mean(r)) if r else float("nan"),
             "missed_views": sum(x < MISSED_RECALL for x in r), "found_by_closer_look": recovered[kind] if zoom else None}
            for kind, r in found.items()], empty


def open_stage(bundle: Path, threshold: float, min_pixels: int):
    """The bundle's segmenter as the runtime runs it (onnxruntime, its own vocabulary)."""
    from runtime.manifest import verify_bundle
    from runtime.segmenter import SegmenterStage
    from runtime.sessions import open_sessions
    from runtime.settings import InferenceConfig

    manifest = verify_bundle(bundle)
    if "segmenter" not in manifest.graphs or not isinstance(manifest.raw.get("segmenter"), dict):
        raise UserError(f"{bundle} has no segmenter: export it with lm-export CKPT --segmenter SEG.pt")
    session = open_sessions(bundle, manifest, ("segmenter",), InferenceConfig())["segmenter"]
    return SegmenterStage(session, manifest.raw["segmenter"], threshold, min_pixels)


def fused_point(features: np.ndarray, spec) -> np.ndarray:
    """The fused floor point (x, y) in metres from a feature vector (``runtime.geometry``'s summary)."""
    return features[-6:-4] * spec.max_range_m


def feature_agreement(predicted, truth, views: list[str], spec=None) -> dict:
    """Per pose (four consecutive views): the segmenter's and the oracle's fused floor point and
    bearing, with the cameras of ``spec`` (the mock's by default)."""
    from runtime.geometry import any_found, geometry_features
    from runtime.target_track import TargetTracker
    from sim.rig import mock_geometry_spec

    spec = spec or mock_geometry_spec()
    tracker = TargetTracker(spec)
    order = tuple(dict.fromkeys(views))
    point_err, bearing_err, both, only_one = [], [], 0, 0
    for start in range(0, len(truth) - len(order) + 1, len(order)):
        sides = []
        for masks in (predicted, truth):
            chosen = tracker.select({v: masks[start + i] if masks[start + i].any() else None for i, v in enumerate(order)})
            sides.append(geometry_features(chosen, spec))
        found = [any_found(f) for f in sides]
        if not any(found):
            continue
        if not all(found):
            only_one += 1
            continue
        both += 1
        ours, oracle = fused_point(sides[0], spec), fused_point(sides[1], spec)
        point_err.append(float(np.hypot(*(ours - oracle))))
        bearing_err.append(abs(float(np.degrees(np.angle(np.exp(1j * (np.arctan2(ours[1], ours[0])
                                                                       - np.arctan2(oracle[1], oracle[0]))))))))

    def pct(values: list[float], q: float) -> float:
        return float(np.percentile(values, q)) if values else float("nan")

    return {"poses_seen": both + only_one, "poses_found_by_one_side": only_one,
            "floor_point_error_m_p50": pct(point_err, 50), "floor_point_error_m_p90": pct(point_err, 90),
            "bearing_error_deg_p50": pct(bearing_err, 50), "bearing_error_deg_p90": pct(bearing_err, 90)}


def format_rows(rows: list[dict]) -> str:
    lines = ["| world | views (with target) | mean IoU | pooled IoU | missed views | false views | floor point error p50 / p90 (m) | bearing error p50 / p90 (deg) | poses seen by one side only |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['world']} | {r['views']} ({r['views_with_target']}) | {r['mean_iou']:.3f} | "
                     f"{r['pooled_iou']:.3f} | {r['missed_views']} | {r['false_views']} | "
                     f"{r['floor_point_error_m_p50']:.3f} / {r['floor_point_error_m_p90']:.3f} | "
                     f"{r['bearing_error_deg_p50']:.1f} / {r['bearing_error_deg_p90']:.1f} | "
                     f"{r['poses_found_by_one_side']} of {r['poses_seen']} |")
    return "\n".join(lines)


def held_out_range(text: str) -> tuple[int, int]:
    """``FIRST+COUNT`` of held-out randomised worlds (``sim.world.HELD_OUT_RANDOM_SEEDS``), in one line if not."""
    from sim.world import HELD_OUT_RANDOM_SEEDS, HELD_OUT_RANDOM_SEEDS_TEXT, seed_range

    worlds = seed_range(text)
    held_out = worlds is not None and worlds[0] in HELD_OUT_RANDOM_SEEDS and sum(worlds) - 1 in HELD_OUT_RANDOM_SEEDS
    if not held_out or worlds[1] < 1:
        raise UserError(f"--by-chair {text!r}: give FIRST+COUNT of held-out randomised worlds (seeds "
                        f"{HELD_OUT_RANDOM_SEEDS_TEXT}), e.g. 4100000+98")
    return worlds


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sim.segmenter_iou", description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="a geometry bundle with a segmenter (lm-export --segmenter)")
    parser.add_argument("--world", nargs="+", default=["random", "map2", "map3", "map4", "map5"],
                        help="worlds to render (map1..map5, map5-same-room, random); default random and MAPs 2-5")
    parser.add_argument("--image-size", default="224x224", help="render size, as the mock's cameras (default 224x224)")
    parser.add_argument("--random-worlds", type=int, default=40, help="held-out randomised worlds for 'random'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threshold", type=float, default=0.5, help="as grounding.segmenter_threshold")
    parser.add_argument("--min-pixels", type=int, default=20, help="as grounding.segmenter_min_pixels")
    parser.add_argument("--by-chair", metavar="FIRST+COUNT",
                        help="instead: the target's pixels found by chair kind (pedestal, four legs) in the "
                             "randomised worlds FIRST .. FIRST+COUNT-1, e.g. 4100000+98 (held-out seeds only)")
    parser.add_argument("--zoom", type=int, choices=[0, 2, 3], default=0,
                        help="--by-chair: also what a closer look at this magnification finds of the views missed "
                             "(grounding.segmenter_zoom), and the views with no chair it marks")
    parser.add_argument("--radius", type=float, default=1.4,
                        help="--by-chair: random poses up to this far from the goal (m, default 1.4)")
    parser.add_argument("--rig", choices=["mock", "spot"], default="mock",
                        help="spot: Spot's four views from its five body cameras (sim/spot_rig.py), greyscale "
                             "unless --rgb; not with --by-chair")
    parser.add_argument("--rgb", action="store_true", help="--rig spot: colour body cameras")
    parser.add_argument("--spot-image-size", default="240x320", help="--rig spot: each body camera's HEIGHTxWIDTH")
    parser.add_argument("--json", metavar="FILE", help="also write the figures here")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        from configs.loader import parse_image_size

        if args.random_worlds < 1:
            raise UserError("--random-worlds must be at least 1")
        if args.rgb and args.rig != "spot":
            raise UserError("--rgb chooses Spot's body cameras' kind: use it with --rig spot")
        if (args.zoom or args.radius != 1.4) and not args.by_chair:
            raise UserError("--zoom and --radius go with --by-chair FIRST+COUNT")
        if not 0 < args.radius <= 5:
            raise UserError(f"--radius must be in (0, 5] m, not {args.radius:g}")
        if args.by_chair and args.rig == "spot":
            raise UserError("--by-chair measures the mock's cameras: leave out --rig spot")
        spot = (SpotCameras(parse_image_size(args.spot_image_size, "--spot-image-size"), greyscale=not args.rgb)
                if args.rig == "spot" else None)
        if args.by_chair:
            first, count = held_out_range(args.by_chair)
            rows, empty = recall_by_chair(Path(args.model), first, count, parse_image_size(args.image_size),
                                          args.threshold, args.min_pixels, args.zoom, args.radius)
            closer = f" | of them, found by a {args.zoom}x closer look" if args.zoom else ""
            print(f"| chair | views showing it | mean recall of its pixels | views missed (recall < 0.2){closer} |\n"
                  f"|---|---|---|---|{'---|' if args.zoom else ''}")
            for r in rows:
                print(f"| {r['chair']} | {r['views']} | {r['mean_recall']:.3f} | {r['missed_views']} |"
                      + (f" {r['found_by_closer_look']} |" if args.zoom else ""))
            if args.zoom:
                print(f"views showing no chair: {empty['views']}; with a mask at the input size "
                      f"{empty['false_at_input_size']}, in a closer look {empty['false_in_closer_look']}")
            if args.json:
                Path(args.json).write_text(json.dumps({"rows": rows, "no_chair": empty} if args.zoom else rows, indent=2) + "\n")
            return 0
        rows = measure(Path(args.model), args.world, parse_image_size(args.image_size), args.random_worlds, args.seed,
                       args.threshold, args.min_pixels, spot)
        print(format_rows(rows))
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
        return 0

    return run_reporting_errors("segmenter-iou", run)


if __name__ == "__main__":
    sys.exit(main())
