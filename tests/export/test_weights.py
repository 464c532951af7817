"""A bundle keeps each distinct weight once, in weights.bin, and steps exactly as it did with its
weights inside every graph."""

import hashlib
import json
import shutil

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from configs.errors import UserError
from export.weights import ALIGN, MIN_BYTES, store_weights_once
from runtime.manifest import WEIGHTS_FILE, sha256_file, verify_bundle
from runtime.policy import Policy
from runtime.settings import InferenceConfig


def inline_copy(bundle, out):
    """The bundle with every tensor back inside its graph and no weights file, as bundles were
    written before 2026-12-20."""
    shutil.copytree(bundle, out)
    manifest = json.loads((out / "manifest.json").read_text())
    for spec in manifest["graphs"].values():
        model = onnx.load(str(out / spec["file"]))  # reads weights.bin
        (out / spec["file"]).write_bytes(model.SerializeToString())
        spec["sha256"] = sha256_file(out / spec["file"])
    del manifest["weights"]
    (out / WEIGHTS_FILE).unlink()
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def external(tensor):
    return {entry.key: entry.value for entry in tensor.external_data}


def test_the_graphs_share_one_weights_file_that_holds_each_tensor_once(tiny_bundle):
    manifest = verify_bundle(tiny_bundle).raw
    weights = manifest["weights"]
    assert weights["file"] == WEIGHTS_FILE and weights["sha256"] == sha256_file(tiny_bundle / WEIGHTS_FILE)
    stored = (tiny_bundle / WEIGHTS_FILE).read_bytes()
    offsets_of: dict[bytes, set[int]] = {}
    for spec in manifest["graphs"].values():
        for tensor in onnx.load(str(tiny_bundle / spec["file"]), load_external_data=False).graph.initializer:
            if tensor.data_location != TensorProto.EXTERNAL:
                assert len(tensor.raw_data) < MIN_BYTES, f"{spec['file']}: {tensor.name} was left inline"
                continue
            where = external(tensor)
            assert where["location"] == WEIGHTS_FILE and int(where["offset"]) % ALIGN == 0
            data = stored[int(where["offset"]):int(where["offset"]) + int(where["length"])]
            offsets_of.setdefault(hashlib.sha256(data).digest(), set()).add(int(where["offset"]))
    assert all(len(offsets) == 1 for offsets in offsets_of.values()), "one tensor was stored twice"
    # The encoder is in encoder.onnx and step.onnx, the head in head.onnx, step.onnx and goal.onnx.
    assert weights["inline_bytes"] > 1.8 * weights["bytes"]


def test_a_bundle_steps_exactly_as_it_did_with_its_weights_inline(tiny_bundle, tmp_path):
    old = Policy.load(inline_copy(tiny_bundle, tmp_path / "inline"), InferenceConfig(warmup_runs=0))
    new = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=0))  # bundles of both kinds load
    rng = np.random.default_rng(0)
    goal = rng.integers(0, 256, (4, 64, 64, 3), np.uint8)
    old._set_goal_views(goal)
    new._set_goal_views(goal)
    for _ in range(3):
        views = rng.integers(0, 256, (4, 64, 64, 3), np.uint8)
        assert np.array_equal(old.infer(views), new.infer(views))


def test_a_missing_weights_file_is_refused_in_one_line(tiny_bundle, tmp_path):
    copy = tmp_path / "b"
    shutil.copytree(tiny_bundle, copy)
    (copy / WEIGHTS_FILE).unlink()
    with pytest.raises(UserError, match="lacks weights.bin, the weights its graphs share: copy the whole bundle"):
        verify_bundle(copy)


def test_a_damaged_weights_file_is_refused(tiny_bundle, tmp_path):
    copy = tmp_path / "b"
    shutil.copytree(tiny_bundle, copy)
    with open(copy / WEIGHTS_FILE, "r+b") as handle:
        handle.seek(ALIGN)
        handle.write(b"\x7f" * 16)
    with pytest.raises(UserError, match="weights.bin does not match the manifest"):
        verify_bundle(copy)


def copy_with_manifest(bundle, out, edit):
    """A copy of ``bundle`` whose manifest ``edit`` changed in place."""
    shutil.copytree(bundle, out)
    manifest = json.loads((out / "manifest.json").read_text())
    edit(manifest)
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def test_a_manifest_that_names_another_weights_file_is_refused(tiny_bundle, tmp_path):
    copy = copy_with_manifest(tiny_bundle, tmp_path / "b", lambda m: m["weights"].update(file="../elsewhere.bin"))
    with pytest.raises(UserError, match="not as weights.bin with its sha256"):
        verify_bundle(copy)


def test_a_weights_file_the_manifest_does_not_describe_is_refused(tiny_bundle, tmp_path):
    # The graphs still read weights.bin, which nothing would check.
    copy = copy_with_manifest(tiny_bundle, tmp_path / "b", lambda m: m.pop("weights"))
    with pytest.raises(UserError, match="has a weights.bin that its manifest does not describe"):
        verify_bundle(copy)


def matmul_graph(path, weight, bias):
    """y = x @ weight + bias, its weight stored as float_data (not raw_data), as onnx.helper writes it."""
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["x", "w"], ["xw"]), helper.make_node("Add", ["xw", "b"], ["y"])], "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, weight.shape[0]])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, weight.shape[1]])],
        [helper.make_tensor("w", TensorProto.FLOAT, weight.shape, weight.ravel().tolist()),
         helper.make_tensor("b", TensorProto.FLOAT, bias.shape, bias.tolist())])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), str(path))
    return path


def test_tensors_written_as_typed_fields_are_stored_once_and_compute_the_same(tmp_path):
    rng = np.random.default_rng(1)
    weight, other = rng.standard_normal((2, 32, 32)).astype(np.float32)
    bias = rng.standard_normal(32).astype(np.float32)  # 128 bytes: stays in its graph
    graphs = {"a": matmul_graph(tmp_path / "a.onnx", weight, bias), "b": matmul_graph(tmp_path / "b.onnx", weight, bias),
              "c": matmul_graph(tmp_path / "c.onnx", other, bias)}
    x = rng.standard_normal((1, 32)).astype(np.float32)

    def outputs():
        return {name: ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]
                for name, path in graphs.items()}

    before = outputs()
    stored = store_weights_once(graphs)
    assert (stored.tensors, stored.distinct) == (3, 2)
    assert stored.inline_bytes == 3 * weight.nbytes and stored.stored_bytes == 2 * weight.nbytes
    assert (tmp_path / WEIGHTS_FILE).stat().st_size == ALIGN + weight.nbytes  # the second tensor starts on a page
    after = outputs()
    assert all(np.array_equal(before[name], after[name]) for name in graphs)
    a = onnx.load(str(graphs["a"]), load_external_data=False).graph.initializer
    assert [t.data_location for t in a] == [TensorProto.EXTERNAL, TensorProto.DEFAULT]


def test_graphs_in_two_directories_are_refused(tmp_path):
    rng = np.random.default_rng(2)
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    weight, bias = rng.standard_normal((32, 32)).astype(np.float32), np.zeros(32, np.float32)
    with pytest.raises(ValueError, match="one directory"):
        store_weights_once({"a": matmul_graph(tmp_path / "one/a.onnx", weight, bias),
                            "b": matmul_graph(tmp_path / "two/b.onnx", weight, bias)})
