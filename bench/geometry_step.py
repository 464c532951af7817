"""Latency of the object-geometry step on this machine: masks, features from them, then the head.

    python -m bench.geometry_step [--model BUNDLE] [--steps 200] [--world two-chairs]

Frames are rendered at the world's test starts (224x224, the mock's rig; MAP 2 unless ``--world``). Without ``--model`` a
random-weight head of the full size (hidden 1024, 5 layers) and a segmenter of the default size
are exported first: the latency does not depend on the weights. Prints, for each mask source
the bundle has (oracle: the simulator's masks as the mock publishes them; segmenter: the
bundle's segmenter on the four RGB views), the median and p99 of the mask stage, the mask
tracking (``runtime.target_track``: with the segmenter, the objects and their appearance too),
the features, the head (onnxruntime, CPU provider) and the whole step, in milliseconds; and the
final alignment's measurement (``runtime.alignment``), which runs only on the steps where the head
decides to stop near the goal, with the step it is added to there; with the segmenter, the closer
look and the tracking after it (``GeometryPolicy.closer_look``), which run only on steps whose masks
give no target, with the step they are added to there.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def full_size_bundle(out: Path) -> Path:
    from export.bundle import export_bundle
    from policy.config import PolicyConfig
    from policy.model import build_policy
    from sim.rig import mock_geometry_spec

    from policy.segmenter import Segmenter

    spec = mock_geometry_spec()
    export_bundle(build_policy(PolicyConfig(encoder="geometry", geometry=spec, views=spec.views)), out,
                  segmenter=Segmenter().eval())
    return out


def time_source(bundle: Path, source: str, renderer, goal, starts, steps: int, prompt: str = "chair") -> dict[str, list[float]]:
    """Per-step stage times (ms) of ``bundle`` with its masks from ``source``."""
    from drivers.base import target_stream
    from runtime.geometry_policy import GeometryPolicy
    from runtime.settings import GroundingConfig

    policy = GeometryPolicy.load(bundle, grounding=GroundingConfig(source=source))

    def streams(pose):
        images = renderer.render(*pose)
        if source == "oracle":  # the mock publishes the views and, beside them, the target's masks
            images.update({target_stream(v): renderer.target_mask(v, *pose).astype(np.uint8) * 255 for v in policy.views})
        return images

    policy.set_goal(streams(goal), prompt)
    frames = [streams(starts[i % len(starts)].pose) for i in range(min(steps, len(starts)))]
    times: dict[str, list[float]] = {"masks": [], "tracking": [], "features": [], "head": [], "step": [],
                                     "alignment": [], "step at a stop": []}
    for i in range(steps):
        began = time.perf_counter()
        masks = policy.prepare(frames[i % len(frames)])
        masked = time.perf_counter()
        followed = policy.tracker.update(masks, masks.to_identify)
        tracked = time.perf_counter()
        current = policy.features(followed)
        middle = time.perf_counter()
        policy.run_head(current, policy.goal)
        end = time.perf_counter()
        policy.alignment.measure(masks.images, followed)
        aligned = time.perf_counter()
        for name, value in (("masks", masked - began), ("tracking", tracked - masked), ("features", middle - tracked),
                            ("head", end - middle), ("step", end - began), ("alignment", aligned - end),
                            ("step at a stop", aligned - began)):
            times[name].append(value * 1e3)
        if source == "segmenter":  # as on a step whose masks gave no target: look closer, track again
            policy.tracker.reset()
            looked = time.perf_counter()
            closer = policy.closer_look(masks)
            policy.tracker.update(closer, closer.to_identify)
            again = time.perf_counter()
            times.setdefault("closer look", []).append((again - looked) * 1e3)
            times.setdefault("step looking closer", []).append((end - began + again - looked) * 1e3)
        policy.tracker.reset()  # the frames jump from start to start: each is a first step
    return times


def main() -> int:
    from runtime.manifest import verify_bundle
    from sim.scene import SceneRenderer
    from sim.world import load_world

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--world", default="map2", help="the world whose test starts are rendered (default map2)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bundle = args.model or full_size_bundle(Path(tmp) / "geometry")
        sources = ["oracle"] + (["segmenter"] if "segmenter" in verify_bundle(bundle).graphs else [])
        world = load_world(args.world)
        renderer = SceneRenderer(world.scene, (224, 224), target_body=world.target_body)
        goal = world.goal_pose(world.target_pose or renderer.body_pose(world.target_body))
        starts = world.starts(goal)
        results = {source: time_source(bundle, source, renderer, goal, starts, args.steps, world.prompt or "chair")
                   for source in sources}
        renderer.close()
    print(f"geometry step, 4 views at 224x224, {world.name}, {args.steps} steps "
          f"({'bundle ' + str(args.model) if args.model else 'random full-size head and segmenter'}):")
    for source, times in results.items():
        print(f"  masks from {source}:")
        for name, values in times.items():
            print(f"    {name:14s} p50 {np.percentile(values, 50):6.2f} ms   p99 {np.percentile(values, 99):6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
