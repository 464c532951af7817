"""Each encoder with each attention: export, then check the bundle independently of the exporter."""

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from export.bundle import export_bundle
from export.settings import ExportConfig
from configs.errors import UserError
from runtime.manifest import BUNDLE_FORMAT, verify_bundle
from tests.conftest import tiny_policy

COMBOS = [(e, a) for e in ("resnet18", "dinov2-s", "gsam2-head") for a in ("uni", "bi")]
# Each export takes 10-40 s here: the slow tier (the fast one exports through lm-export's tests).
PARAMS = [pytest.param(combo, id="-".join(combo), marks=pytest.mark.slow) for combo in COMBOS]


# The seeds of the suite's other tiny models of the same kind (tiny_bundle, the bare state dict of
# test_export_cli, its gsam2 head): their graphs are exported once (tests/graph_cache.py).
SEEDS = {("resnet18", "uni"): 2, ("resnet18", "bi"): 0, ("gsam2-head", "uni"): 0}


@pytest.fixture(scope="module", params=PARAMS)
def exported(request, tmp_path_factory):
    encoder, attention = request.param
    policy = tiny_policy(encoder, attention, seed=SEEDS.get((encoder, attention), 11))
    out = tmp_path_factory.mktemp("bundles") / f"{encoder}-{attention}"
    manifest = export_bundle(policy, out, ExportConfig(), source={"checkpoint": "test"})
    return policy, out, manifest


def run_bundle(out, manifest, current_views, goal_views, boxes=()):
    """What a robot does with the bundle: encoder on both view sets, then the head (with gsam2 boxes)."""
    head = ort.InferenceSession(str(out / "head.onnx"), providers=["CPUExecutionProvider"])
    shape = manifest["tokens"]["shape"]
    if "encoder" in manifest["graphs"]:
        encoder = ort.InferenceSession(str(out / "encoder.onnx"), providers=["CPUExecutionProvider"])
        current = encoder.run(None, {"views": current_views})[0].reshape(-1, *shape)
        goal = encoder.run(None, {"views": goal_views})[0].reshape(-1, *shape)
    else:
        current, goal = current_views, goal_views
    return head.run(None, dict(zip(manifest["io_names"]["head"]["inputs"], (current, goal, *boxes))))[0]


def test_the_manifest_describes_the_bundle(exported):
    policy, out, manifest = exported
    config = policy.config
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk == manifest
    assert manifest["format"] == BUNDLE_FORMAT
    assert (manifest["encoder"], manifest["attention"]) == (config.encoder, config.attention)
    assert manifest["views"] == ["front", "left", "right", "back"]
    assert manifest["tokens"]["shape"] == list(config.token_shape)
    assert manifest["action"]["class_to_sign"] == [-1, 0, 1] and manifest["action"]["stop"] == [1, 1, 1]
    assert manifest["normalization"]["mean"] == [0.485, 0.456, 0.406]
    assert set(manifest["versions"]) >= {"torch", "onnx", "onnxruntime"}
    assert manifest["parity"]["samples"] >= 8 and manifest["parity"]["max_abs_logit_diff"] <= 1e-4
    expected_graphs = {"head"} if config.encoder == "gsam2-head" else {"encoder", "head", "goal", "step"}
    assert set(manifest["graphs"]) == expected_graphs
    assert sorted(p.name for p in out.iterdir()) == sorted([f"{g}.onnx" for g in expected_graphs] + ["manifest.json", "weights.bin"])
    verify_bundle(out)  # sha256 of every graph matches


def test_graphs_take_uint8_views_with_a_dynamic_batch_and_static_size(exported):
    policy, out, manifest = exported
    if "encoder" not in manifest["graphs"]:
        pytest.skip("gsam2-head bundles have no image encoder yet")
    height, width = policy.config.image_size
    (views,) = manifest["graphs"]["encoder"]["inputs"]
    assert views["dtype"] == "uint8" and views["shape"][1:] == [height, width, 3]
    assert isinstance(views["shape"][0], str)
    model = onnx.load(str(out / "encoder.onnx"))
    props = {p.key: p.value for p in model.metadata_props}
    assert props["lastmeter.role"] == "encoder" and props["lastmeter.encoder"] == policy.config.encoder
    if policy.config.encoder == "resnet18":
        # the ImageNet normalisation is folded into the first convolution: one subtraction per pixel,
        # of a full-shape mean (a (1, 3, 1, 1) one broadcasts slowly once onnxruntime makes it NHWC)
        ops = [node.op_type for node in model.graph.node]
        assert "Div" not in ops and ops.count("Sub") == 1
        (sub,) = [node for node in model.graph.node if node.op_type == "Sub"]
        constants = {i.name: list(i.dims) for i in model.graph.initializer}
        assert [constants[name] for name in sub.input if name in constants] == [[1, 3, height, width]]


def test_onnxruntime_gives_pytorchs_logits_and_actions(exported):
    policy, out, manifest = exported
    rng = np.random.default_rng(123)
    config = policy.config
    for batch in (1, 3):
        if config.encoder == "gsam2-head":
            current = rng.random((batch, *config.token_shape), dtype=np.float32)
            goal = rng.random((batch, *config.token_shape), dtype=np.float32)
            torch_current, torch_goal = torch.from_numpy(current), torch.from_numpy(goal)
        else:
            shape = (batch * len(config.views), *config.image_size, 3)
            current = rng.integers(0, 256, shape, dtype=np.uint8)
            goal = rng.integers(0, 256, shape, dtype=np.uint8)

            def as_torch(views):
                t = torch.from_numpy(views).float().div(255).permute(0, 3, 1, 2)
                return t.reshape(batch, len(config.views), 3, *config.image_size)

            torch_current, torch_goal = as_torch(current), as_torch(goal)
        boxes = tuple(rng.random((batch, 5), dtype=np.float32) for _ in range(2)) if config.box_inputs else ()
        logits = run_bundle(out, manifest, current, goal, boxes)
        with torch.no_grad():
            expected = policy(torch_current, torch_goal, *map(torch.from_numpy, boxes)).numpy()
        assert logits.shape == (batch, 3, 3)
        assert np.max(np.abs(logits - expected)) <= 1e-4
        assert np.array_equal(logits.argmax(-1), expected.argmax(-1))


def test_the_step_and_goal_graphs_give_the_encoder_and_heads_logits(exported):
    policy, out, manifest = exported
    if policy.config.encoder == "gsam2-head":
        assert "step" not in manifest["io_names"]  # its runner steps the head with its own features
        return
    io = manifest["io_names"]
    state_names = ["goal_keys", "goal_values", "goal_decoder"] + (["goal_queries"] if policy.config.attention == "bi" else [])
    assert io["goal"] == {"input": "goal_tokens", "outputs": state_names}
    assert io["step"] == {"inputs": ["views", *state_names], "outputs": ["logits", "view_tokens"]}
    assert manifest["parity"]["step_max_abs_logit_diff"] <= 1e-4
    rng = np.random.default_rng(5)
    shape = (len(policy.config.views), *policy.config.image_size, 3)
    current, goal_views = (rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(2))
    session = {g: ort.InferenceSession(str(out / f"{g}.onnx"), providers=["CPUExecutionProvider"]) for g in ("step", "goal")}
    (goal_tokens,) = session["step"].run(["view_tokens"], {"views": goal_views, **{
        name: np.zeros([1 if isinstance(d, str) else d for d in spec["shape"]], np.float32)
        for name, spec in ((i["name"], i) for i in manifest["graphs"]["step"]["inputs"][1:])}})
    state = dict(zip(state_names, session["goal"].run(state_names, {"goal_tokens": goal_tokens})))
    logits = session["step"].run(["logits"], {"views": current, **state})[0]
    assert np.max(np.abs(logits - run_bundle(out, manifest, current, goal_views))) <= 1e-4


def test_a_tampered_graph_fails_verification(exported, tmp_path):
    _, out, _ = exported
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    with open(copy / "head.onnx", "r+b") as handle:
        handle.seek(-8, 2)
        handle.write(b"\x00" * 8)
    with pytest.raises(UserError, match="does not match the manifest"):
        verify_bundle(copy)
