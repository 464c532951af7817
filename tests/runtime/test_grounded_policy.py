"""A complete Grounded SAM2 bundle (tiny random detector, SAM2 and head) run without torch's help."""

import json

import numpy as np
import pytest

from export.cli import main as export_main
from policy import save_checkpoint
from runtime.errors import UserError
from runtime.grounded_policy import GroundedPolicy
from runtime.safety import Supervisor
from runtime.settings import GroundingConfig, SafetyConfig
from tests.conftest import tiny_policy

VIEWS = ("front", "left", "right", "back")


@pytest.fixture(scope="module")
def bundle(tiny_gsam2_bundle):
    return tiny_gsam2_bundle


def images(seed):
    rng = np.random.default_rng(seed)
    return {v: rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8) for v in VIEWS}


def test_the_bundle_holds_every_stage_and_its_vocabulary(bundle):
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert set(manifest["graphs"]) == {"detector", "sam2_encoder", "sam2_decoder", "head"}
    assert manifest["grounding"]["text_length"] == 12 and (bundle / manifest["grounding"]["vocab"]).is_file()


def test_a_step_grounds_every_view_and_gives_logits(bundle):
    # thresholds 0: random weights find "something" in every view, so every stage runs
    policy = GroundedPolicy.load(bundle, grounding=GroundingConfig(box_threshold=0.0, text_threshold=0.0))
    policy.set_goal(images(0), "green chair")
    assert policy.goal.features.found
    logits = policy.infer(policy.prepare(images(1)))
    assert logits.shape == (1, 3, 3) and np.isfinite(logits).all()
    assert policy.found and set(policy.last.boxes) == set(VIEWS)
    assert all(policy.last.masks[v].shape == (120, 160) for v in VIEWS)


def test_a_target_the_detector_never_finds_ends_the_episode_as_target_lost(bundle):
    policy = GroundedPolicy.load(bundle, grounding=GroundingConfig(box_threshold=1.0))  # nothing passes
    policy.set_goal(images(0), "green chair")
    supervisor = Supervisor(SafetyConfig(max_lost_steps=3))
    verdicts = []
    for step in range(3):
        policy.infer(policy.prepare(images(step + 1)))
        assert not policy.found and not policy.last.features.tokens.any()  # zeros, as the head was trained with
        verdicts.append(supervisor.review_grounding(policy.found))
    assert verdicts[-1].ends_episode and verdicts[-1].reasons() == ["target_lost"]


def test_a_bundle_without_its_grounding_stages_is_refused(bundle, tmp_path):
    checkpoint = save_checkpoint(tiny_policy("gsam2-head"), tmp_path / "head.pt")
    assert export_main([str(checkpoint), "-o", str(tmp_path / "b"), "-q"]) == 0
    with pytest.raises(UserError, match="not a complete Grounded SAM2 bundle"):
        GroundedPolicy.load(tmp_path / "b")


def test_a_grounded_policy_needs_a_prompt(bundle):
    policy = GroundedPolicy.load(bundle)
    with pytest.raises(UserError, match="--prompt"):
        policy.set_goal(images(0), None)
