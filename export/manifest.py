"""The bundle's manifest and each graph's own metadata, as lm-export writes them.

``runtime.manifest`` is the reading side (the contract); this is the writing side, shared by the
image-encoder and Grounded SAM2 bundles (``export.bundle``) and the geometry bundles
(``export.geometry``).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import onnx
import onnxruntime
import torch

from export.graphs import ENCODER_INPUT, ENCODER_OUTPUT, HEAD_OUTPUT, head_inputs
from export.parity import ParityReport
from export.weights import StoredWeights, store_weights_once
from policy.config import IMAGENET_MEAN, IMAGENET_STD, PolicyConfig
from runtime.manifest import BUNDLE_FORMAT, MANIFEST_NAME, action_table, sha256_file


def io_specs(path: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    model = onnx.load(str(path), load_external_data=False)

    def spec(value: onnx.ValueInfoProto) -> dict[str, Any]:
        tensor = value.type.tensor_type
        dims = [d.dim_param if d.dim_param else d.dim_value for d in tensor.shape.dim]
        return {"name": value.name, "shape": dims, "dtype": onnx.helper.tensor_dtype_to_np_dtype(tensor.elem_type).name}

    return [spec(v) for v in model.graph.input], [spec(v) for v in model.graph.output]


def stamp_metadata(path: Path, role: str, config: PolicyConfig) -> None:
    """Each graph carries its own contract in ``metadata_props`` as well as in the manifest."""
    stamp_props(path, {
        "lastmeter.format": BUNDLE_FORMAT,
        "lastmeter.role": role,
        "lastmeter.encoder": config.encoder,
        "lastmeter.attention": config.attention,
        "lastmeter.policy_config": json.dumps(config.to_dict(), sort_keys=True),
    })


def stamp_props(path: Path, props: dict[str, str]) -> None:
    """Replace a graph's ``metadata_props`` with ``props``."""
    model = onnx.load(str(path))
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=key, value=value))
    onnx.save(model, str(path))


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        lastmeter = version("lastmeter")
    except PackageNotFoundError:
        lastmeter = "unknown"
    return {"lastmeter": lastmeter, "torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": onnxruntime.__version__}


def build_manifest(
    config: PolicyConfig,
    graphs: dict[str, Path],
    opset: int,
    parity: ParityReport,
    source: dict[str, Any] | None,
    precision: str = "fp32",
) -> dict[str, Any]:
    """The manifest of the checked ``graphs`` as they will be published: their large tensors are
    first moved into one shared weights file, each distinct tensor once (``export.weights``), so
    the sha256s describe the files as shipped."""
    height, width = config.image_size
    weights, graph_specs = stored_graphs(graphs)
    return {
        "format": BUNDLE_FORMAT,
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "encoder": config.encoder,
        "attention": config.attention,
        "pooling": config.pooling,
        "policy_config": config.to_dict(),
        "views": list(config.views),
        "input": (
            {"height": height, "width": width, "channels": 3, "dtype": "uint8", "layout": "NHWC", "color": "RGB"}
            if config.encoder != "gsam2-head"
            else {"height": height, "width": width, "channels": 3, "dtype": "float32", "layout": "features"}
        ),
        "normalization": {
            "scale": 1.0 / 255.0,
            "mean": list(IMAGENET_MEAN),
            "std": list(IMAGENET_STD),
            "in_graph": config.encoder != "gsam2-head",
        },
        "tokens": {"shape": list(config.token_shape), "dtype": "float32", "layout": "VCHW"},
        "action": action_table(),
        "opset": opset,
        "graphs": graph_specs,
        "weights": weights.to_dict(),
        "io_names": {
            "encoder": {"input": ENCODER_INPUT, "output": ENCODER_OUTPUT},
            "head": {"inputs": list(head_inputs(config)), "output": HEAD_OUTPUT},
        },
        "versions": versions(),
        "parity": parity.to_dict(),
        "source": source or {},
        "precision": precision,
    }


def stored_graphs(graphs: dict[str, Path]) -> tuple[StoredWeights, dict[str, dict[str, Any]]]:
    """The shared weights file written (``export.weights``) and each graph's manifest entry as
    the graph is then published: file, sha256, inputs and outputs."""
    weights = store_weights_once(graphs)
    specs = {}
    for role, path in graphs.items():
        inputs, outputs = io_specs(path)
        specs[role] = {"file": path.name, "sha256": sha256_file(path), "inputs": inputs, "outputs": outputs}
    return weights, specs


@contextlib.contextmanager
def staging_dir(out_dir: Path) -> Iterator[Path]:
    """A hidden sibling of ``out_dir`` to write a bundle into, removed on the way out, so that a
    failed export never leaves a half-written bundle that a robot could load."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    try:
        yield staging
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def publish(staging: Path, out_dir: Path, manifest: dict[str, Any]) -> None:
    """Write the manifest last, then move the checked bundle into place (replacing a previous one)."""
    (staging / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n")
    if out_dir.exists():
        shutil.rmtree(out_dir)
    staging.rename(out_dir)
