"""The bundle shipped in the package (``builtin:object-centric``): the files its manifest names, a
robot-side load without torch, and its provenance (the checkpoints, the recipe, the commit) still
agreeing with the repository. docs/shipped-bundle.md says how it is made."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from configs import default_config_path
from configs.loader import apply_overrides, build_dataclass, load_config, to_dict
from export.ship import ROOT, recipe_overrides
from runtime.default_model import shipped_bundle
from runtime.manifest import MANIFEST_NAME, sha256_file
from training.settings import TrainConfig

SHIPPED = shipped_bundle()
MANIFEST = json.loads((SHIPPED / MANIFEST_NAME).read_text())
#: Recipe settings added after the shipped bundle was made, at the values that keep its recipe.
SETTINGS_SINCE: dict = {}  # none since the head was made again (f720b2c)
#: The issue's ceiling on the shipped bundle's size.
MAX_BYTES = 5_000_000


def test_the_shipped_files_are_the_ones_the_manifest_names_and_nothing_else():
    named = {spec["file"]: spec["sha256"] for spec in MANIFEST["graphs"].values()}
    named[MANIFEST["weights"]["file"]] = MANIFEST["weights"]["sha256"]
    assert {name: sha256_file(SHIPPED / name) for name in named} == named
    assert sorted(p.name for p in SHIPPED.iterdir()) == sorted([*named, MANIFEST_NAME])


def test_the_shipped_bundle_is_small_enough_for_the_package():
    assert sum(p.stat().st_size for p in SHIPPED.iterdir()) <= MAX_BYTES


def test_the_shipped_bundle_is_the_object_centric_head_with_its_segmenter():
    assert MANIFEST["encoder"] == "geometry" and MANIFEST["segmenter"]["categories"] == ["chair"]
    assert MANIFEST["segmenter"]["precision"] == "fp32"  # the same bytes whichever CPU exported it
    config = MANIFEST["policy_config"]
    assert (config["hidden_dim"], config["decoder_layers"]) == (512, 4)


def test_it_loads_and_steps_without_torch_on_the_mocks_views():
    code = """
import importlib.abc, sys
class NoTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "torchvision", "transformers"):
            raise ImportError(f"{name} is not on the robot")
sys.meta_path.insert(0, NoTorch())
from configs import default_config_path
from configs.loader import load_config
from runtime.bundles import open_policy
from runtime.default_model import resolve_model
from runtime.settings import RuntimeConfig
from sim.scene import SceneRenderer
from sim.world import load_world
policy = open_policy(resolve_model(None), load_config(RuntimeConfig, default_config_path("runtime")))
world = load_world("map5")
renderer = SceneRenderer(world.scene, (224, 224), policy.views, target_body=world.target_body)
goal = world.goal_pose(renderer.body_pose(world.target_body))
policy.set_goal(renderer.render(*goal), world.prompt)
logits = policy.infer(policy.prepare(renderer.render(goal[0] + 0.8, goal[1], goal[2])))
print(tuple(logits.shape), policy.found, sorted(m for m in ("torch", "transformers") if m in sys.modules))
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split("\n")[-2] == "(1, 3, 3) True []"


def test_its_provenance_names_the_checked_in_checkpoints():
    source = MANIFEST["source"]
    assert sha256_file(ROOT / source["checkpoint"]) == source["sha256"]
    segmenter = source["segmenter"]
    assert sha256_file(ROOT / segmenter["checkpoint"]) == segmenter["sha256"] == MANIFEST["segmenter"]["source"]["sha256"]
    recorded = json.loads((ROOT / source["checkpoint"]).with_suffix(".json").read_text())
    assert recorded["settings"] == source["recipe"]["settings"]


def test_the_recorded_recipe_is_todays_recipe_with_its_overrides():
    """A change to the recipe's settings (configs/train.yaml) makes the shipped bundle stale: remake it
    (docs/shipped-bundle.md) in the same change."""
    recipe = MANIFEST["source"]["recipe"]
    today = to_dict(load_config(TrainConfig, default_config_path("train"), None, recipe_overrides(recipe["command"])).recipe)
    assert {key: today[key] for key in recipe["settings"]} == recipe["settings"]
    # Settings added since, each at the value that does what the recipe did before it existed.
    assert {key: value for key, value in today.items() if key not in recipe["settings"]} == SETTINGS_SINCE


def test_the_recorded_commit_is_in_this_repositorys_history():
    if not (ROOT / ".git").exists() or shutil.which("git") is None:
        pytest.skip("not a git checkout")
    shallow = subprocess.run(["git", "rev-parse", "--is-shallow-repository"], capture_output=True, text=True, cwd=ROOT)
    if shallow.stdout.strip() == "true":
        pytest.skip("a shallow clone holds no history to look in")
    for commit in (MANIFEST["source"]["recipe"]["commit"], MANIFEST["source"]["segmenter"]["recipe"]["commit"]):
        found = subprocess.run(["git", "merge-base", "--is-ancestor", commit, "HEAD"], capture_output=True, cwd=ROOT)
        assert found.returncode == 0, f"commit {commit} is not an ancestor of HEAD"


@pytest.mark.slow
def test_exporting_the_checked_in_checkpoints_again_gives_the_shipped_graphs(tmp_path):
    from export.ship import ship

    source = MANIFEST["source"]
    head = ROOT / source["checkpoint"]
    manifest = ship(head, head.with_suffix(".json"), ROOT / source["segmenter"]["checkpoint"],
                    source["recipe"]["commit"], tmp_path / "again", quiet=True)
    assert {role: spec["sha256"] for role, spec in manifest["graphs"].items()} == \
        {role: spec["sha256"] for role, spec in MANIFEST["graphs"].items()}
    assert manifest["weights"]["sha256"] == MANIFEST["weights"]["sha256"]
    assert manifest["source"] == MANIFEST["source"]


def test_the_recipe_overrides_are_read_from_the_recorded_command():
    assert recipe_overrides("lm-train --recipe object-centric --set recipe.hidden_dim=512 --set a.b=1 -o X") == \
        ["recipe.hidden_dim=512", "a.b=1"]
    data = apply_overrides({"recipe": {}}, recipe_overrides(MANIFEST["source"]["recipe"]["command"]))
    assert build_dataclass(TrainConfig, data).recipe.hidden_dim == MANIFEST["policy_config"]["hidden_dim"]


def test_the_checkpoint_beside_the_bundle_is_a_path_in_the_repository():
    assert not Path(MANIFEST["source"]["checkpoint"]).is_absolute()
    assert "/tmp" not in json.dumps(MANIFEST) and "/work" not in json.dumps(MANIFEST)
