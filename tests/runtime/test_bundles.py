"""One loader for every bundle (runtime/bundles.py): the manifest's kind picks the runner, and every
runner, like the simulation's expert, satisfies the loop's step contract (runtime/step_policy.py)."""

from types import SimpleNamespace

import pytest

from runtime.bundles import KINDS, bundle_kind, open_policy
from runtime.settings import RuntimeConfig
from runtime.step_policy import StepPolicy


def test_the_manifest_says_the_kind():
    assert bundle_kind(SimpleNamespace(encoder="geometry", raw={})) == "geometry"
    assert bundle_kind(SimpleNamespace(encoder="gsam2-head", raw={"grounding": {"detector": "grounding-dino"}})) == "grounded"
    assert bundle_kind(SimpleNamespace(encoder="resnet18", raw={})) == "image"
    assert KINDS == ("geometry", "grounded", "image")


def test_an_image_bundle_opens_as_a_policy_that_keeps_the_step_contract(tiny_bundle):
    from runtime.policy import Policy

    policy = open_policy(tiny_bundle, RuntimeConfig())
    assert type(policy) is Policy and isinstance(policy, StepPolicy)
    assert policy.views == ("front", "left", "right", "back") and policy.at_goal() is False


def test_the_expert_keeps_the_step_contract_too():
    from sim.expert import ExpertPolicy
    from sim.settings import ExpertConfig

    expert = ExpertPolicy((0.0, 0.0, 0.0), lambda: (1.0, 0.0, 0.0), ExpertConfig())
    assert isinstance(expert, StepPolicy) and expert.at_goal() is False


def test_a_missing_bundle_is_one_line_from_the_loader(tmp_path):
    from configs.errors import UserError

    with pytest.raises(UserError, match="does not exist"):
        open_policy(tmp_path / "nowhere", RuntimeConfig())
