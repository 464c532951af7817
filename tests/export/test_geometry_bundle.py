"""A geometry checkpoint through lm-export into a bundle the runtime steps without torch."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from configs.errors import UserError
from export.bundle import export_bundle
from policy.checkpoint import load_checkpoint, save_checkpoint
from policy.config import PolicyConfig
from policy.model import build_policy
from runtime.geometry import CameraGeometry, GeometrySpec, geometry_features
from runtime.settings import GroundingConfig

SPEC = GeometrySpec(cameras=(CameraGeometry("front", 0.0, 110.0, 7.0, 0.55, 0.45, 0.0),
                             CameraGeometry("back", 180.0, 110.0, 7.0, 0.55, -0.45, 0.0)), columns=4, bearing_bins=12)


def masks(seed):
    rng = np.random.default_rng(seed)
    out = {}
    for view in SPEC.views:
        mask = np.zeros((48, 48), bool)
        x, y = rng.integers(0, 40, 2)
        mask[y:y + 8, x:x + 6] = True
        out[view] = mask
    return out


def as_streams(view_masks):
    """Masks as the mock publishes them: blank camera images and ``<view>_target`` streams."""
    from drivers.base import target_stream

    return {**{v: np.zeros((48, 48, 3), np.uint8) for v in SPEC.views},
            **{target_stream(v): (view_masks[v] * 255).astype(np.uint8) for v in SPEC.views}}


@pytest.fixture(scope="module")
def geometry_bundle(tmp_path_factory):
    torch.manual_seed(0)
    config = PolicyConfig(encoder="geometry", geometry=SPEC, views=SPEC.views, hidden_dim=32, decoder_layers=3,
                          image_size=(48, 48))
    model = build_policy(config)
    features = torch.from_numpy(np.stack([geometry_features(masks(s), SPEC) for s in range(20)]))
    model.set_feature_statistics(features)
    root = tmp_path_factory.mktemp("geometry")
    checkpoint = save_checkpoint(model, root / "geometry.pt")
    loaded, _ = load_checkpoint(checkpoint)
    export_bundle(loaded, root / "bundle")
    return loaded, root / "bundle"


def test_the_loader_opens_a_geometry_bundle_with_its_runner(geometry_bundle):
    from runtime.bundles import open_policy
    from runtime.geometry_policy import GeometryPolicy
    from runtime.settings import RuntimeConfig
    from runtime.step_policy import StepPolicy

    config = RuntimeConfig()
    oracle = dataclasses.replace(config, grounding=dataclasses.replace(config.grounding, source="oracle"))
    policy = open_policy(geometry_bundle[1], oracle)  # no segmenter in this bundle: the mock's masks
    assert type(policy) is GeometryPolicy and isinstance(policy, StepPolicy) and policy.oracle


def test_the_bundle_carries_the_feature_specification_and_one_head_graph(geometry_bundle):
    _, bundle = geometry_bundle
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["encoder"] == "geometry" and set(manifest["graphs"]) == {"head"}
    assert GeometrySpec.from_dict(manifest["geometry"]) == SPEC
    assert manifest["parity"]["max_abs_logit_diff"] <= 1e-4


def test_the_runtime_steps_the_bundle_like_torch(geometry_bundle):
    from runtime.geometry_policy import GeometryPolicy

    from runtime.alignment import AlignmentConfig
    from runtime.target_track import TrackingConfig

    model, bundle = geometry_bundle
    # the head alone: every masked pixel is the target's (no choice among objects), no final alignment
    policy = GeometryPolicy.load(bundle, grounding=GroundingConfig(source="oracle"),
                                 tracking=TrackingConfig(identity=False), alignment=AlignmentConfig(enabled=False))
    policy.set_goal(as_streams(masks(100)))
    for seed in range(5):
        policy.restart()  # the masks jump across the views from seed to seed: each is a first step
        logits = policy.infer(policy.prepare(as_streams(masks(seed))))
        with torch.no_grad():
            reference = model(torch.from_numpy(geometry_features(masks(seed), SPEC)[None]),
                              torch.from_numpy(geometry_features(masks(100), SPEC)[None])).numpy()
        assert np.abs(logits - reference).max() <= 1e-4
    assert policy.found


def test_a_geometry_bundle_without_a_mask_stage_refuses_the_detector_source(geometry_bundle):
    from runtime.geometry_policy import GeometryPolicy

    with pytest.raises(UserError, match="grounding.source=oracle"):
        GeometryPolicy.load(geometry_bundle[1], grounding=GroundingConfig(source="detector"))


def test_the_goal_must_show_the_target(geometry_bundle):
    from runtime.geometry_policy import GeometryPolicy

    policy = GeometryPolicy.load(geometry_bundle[1], grounding=GroundingConfig(source="oracle"))
    blank = as_streams({v: np.zeros((48, 48), bool) for v in SPEC.views})
    with pytest.raises(UserError, match="do not show the target"):
        policy.set_goal(blank)


def test_loading_and_stepping_the_bundle_leaves_torch_unloaded(geometry_bundle):
    code = ("import sys, numpy as np\n"
            "from runtime.geometry_policy import GeometryPolicy\n"
            "from runtime.settings import GroundingConfig\n"
            f"p = GeometryPolicy.load({str(geometry_bundle[1])!r}, grounding=GroundingConfig(source='oracle'))\n"
            "f = np.zeros(p.spec.size, np.float32); f[-1] = 1\n"
            "p.run_head(f, f)\n"
            "sys.exit(1 if 'torch' in sys.modules else 0)\n")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_the_runtime_holds_a_briefly_missed_target_and_then_reports_it_lost(geometry_bundle):
    from runtime.geometry_policy import GeometryPolicy
    from runtime.target_track import TrackingConfig

    _, bundle = geometry_bundle
    policy = GeometryPolicy.load(bundle, grounding=GroundingConfig(source="oracle"), tracking=TrackingConfig(hold_steps=1))
    policy.set_goal(as_streams(masks(100)))
    seen = policy.infer(policy.prepare(as_streams(masks(1))))
    empty = {v: np.zeros((48, 48), bool) for v in SPEC.views}
    held = policy.infer(policy.prepare(as_streams(empty)))
    assert policy.found and np.array_equal(held, seen)  # the step before's masks, so the same decision
    policy.infer(policy.prepare(as_streams(empty)))
    assert not policy.found
    policy.restart()
    policy.infer(policy.prepare(as_streams(empty)))
    assert not policy.found
