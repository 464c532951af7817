"""A complete Grounded SAM2 bundle (tiny random detector, SAM2 and head) run without torch's help."""

import json

import numpy as np
import pytest

from export.cli import main as export_main
from policy import save_checkpoint
from configs.errors import UserError
from runtime.grounded.policy import GroundedPolicy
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
    assert manifest["grounding"]["text_length"] == 12 and (bundle / manifest["grounding"]["tokenizer"]).is_file()


def test_the_loader_opens_a_grounded_bundle_with_its_runner(bundle):
    from runtime.bundles import open_policy
    from runtime.settings import RuntimeConfig
    from runtime.step_policy import StepPolicy

    policy = open_policy(bundle, RuntimeConfig())
    assert type(policy) is GroundedPolicy and isinstance(policy, StepPolicy)


def test_a_step_grounds_every_view_and_gives_logits(bundle):
    # thresholds 0: random weights find "something" in every view, so every stage runs
    policy = GroundedPolicy.load(bundle, grounding=GroundingConfig(box_threshold=0.0, text_threshold=0.0))
    policy.set_goal(images(0), "green chair")
    assert policy.goal.features.found
    logits = policy.infer(policy.prepare(images(1)))
    assert logits.shape == (1, 3, 3) and np.isfinite(logits).all()
    assert policy.found and set(policy.last.boxes) == set(VIEWS)
    assert all(policy.last.masks[v].shape == (120, 160) for v in VIEWS)


def test_an_owlv2_bundle_embeds_the_prompt_once_and_grounds_every_view(tiny_owlv2_bundle):
    policy = GroundedPolicy.load(tiny_owlv2_bundle, grounding=GroundingConfig(owlv2_threshold=0.0))
    policy.set_goal(images(0), "green chair")
    query = policy.detector.query
    assert query.shape == (1, 32) and policy.goal.features.found
    logits = policy.infer(policy.prepare(images(1)))
    assert logits.shape == (1, 3, 3) and np.isfinite(logits).all() and policy.detector.query is query
    assert policy.found and all(policy.last.masks[v].shape == (120, 160) for v in VIEWS)
    nothing = GroundedPolicy.load(tiny_owlv2_bundle, grounding=GroundingConfig(owlv2_threshold=1.0))
    nothing.set_goal(images(0), "green chair")
    nothing.infer(nothing.prepare(images(1)))
    assert not nothing.found


def test_oracle_grounding_takes_the_simulators_masks_instead_of_the_detector(bundle):
    policy = GroundedPolicy.load(bundle, grounding=GroundingConfig(source="oracle", box_threshold=1.0))
    assert policy.streams == VIEWS + tuple(f"{v}_target" for v in VIEWS)
    with pytest.raises(KeyError, match="front_target"):
        policy.prepare(images(0))  # the masks are part of the input now
    frames = images(0)
    for view in VIEWS:
        mask = np.zeros((120, 160), np.uint8)
        if view == "front":
            mask[40:80, 60:100] = 255
        frames[f"{view}_target"] = mask
    policy.set_goal(frames, "green chair")  # a detector that finds nothing (threshold 1) is not asked
    assert policy.goal.boxes["front"].box == (60.0, 40.0, 100.0, 80.0) and policy.goal.boxes["left"] is None
    assert policy.goal.features.found and policy.goal.features.box[0] == pytest.approx(60 / 160 / 4, abs=0.02)
    logits = policy.infer(policy.prepare(frames))
    assert logits.shape == (1, 3, 3) and policy.found
    for view in VIEWS:
        frames[f"{view}_target"] = np.zeros((120, 160), np.uint8)
    policy.infer(policy.prepare(frames))
    assert not policy.found  # the target out of every view: target_lost after max_lost_steps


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
