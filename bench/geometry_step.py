"""Latency of the object-geometry step on this machine: features from four masks, then the head.

    python -m bench.geometry_step [--model BUNDLE] [--steps 200]

Masks are the simulator's, rendered at MAP 2's test starts (224x224, the mock's rig); without
``--model`` a random-weight head of the full size (hidden 1024, 5 layers) is exported first: the
latency does not depend on the weights. Prints the median and p99 of the mask tracking
(``runtime.target_track``), the features, the head (onnxruntime, CPU provider) and the whole
step, in milliseconds.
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

    spec = mock_geometry_spec()
    export_bundle(build_policy(PolicyConfig(encoder="geometry", geometry=spec, views=spec.views)), out)
    return out


def main() -> int:
    from drivers.base import target_stream
    from runtime.geometry_policy import GeometryPolicy
    from runtime.settings import GroundingConfig
    from sim.scene import SceneRenderer
    from sim.world import load_world

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bundle = args.model or full_size_bundle(Path(tmp) / "geometry")
        policy = GeometryPolicy.load(bundle, grounding=GroundingConfig(source="oracle"))
        world = load_world("map2")
        renderer = SceneRenderer(world.scene, (224, 224), target_body=world.target_body)
        goal = world.goal_pose(renderer.body_pose(world.target_body))
        starts = world.starts(goal)

        def streams(pose):
            return {**{v: np.zeros((224, 224, 3), np.uint8) for v in policy.views},
                    **{target_stream(v): renderer.target_mask(v, *pose).astype(np.uint8) * 255 for v in policy.views}}

        policy.set_goal(streams(goal))
        frames = [streams(starts[i % len(starts)].pose) for i in range(min(args.steps, len(starts)))]
        track_ms, features_ms, head_ms, step_ms = [], [], [], []
        for i in range(args.steps):
            masks = policy.prepare(frames[i % len(frames)])
            began = time.perf_counter()
            followed = policy.tracker.update(masks)
            tracked = time.perf_counter()
            current = policy.features(followed)
            middle = time.perf_counter()
            policy.run_head(current, policy.goal)
            end = time.perf_counter()
            track_ms.append((tracked - began) * 1e3)
            features_ms.append((middle - tracked) * 1e3)
            head_ms.append((end - middle) * 1e3)
            step_ms.append((end - began) * 1e3)
            policy.tracker.reset()  # the frames jump from start to start: each is a first step
        renderer.close()
    print(f"geometry step, 4 views at 224x224, {args.steps} steps ({'bundle ' + str(args.model) if args.model else 'random full-size head'}):")
    for name, values in (("tracking", track_ms), ("features", features_ms), ("head", head_ms), ("step", step_ms)):
        print(f"  {name:9s} p50 {np.percentile(values, 50):6.2f} ms   p99 {np.percentile(values, 99):6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
