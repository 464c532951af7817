"""Exports an object-geometry policy: its head in ONNX, checked against PyTorch, and the feature
specification (camera rig, layout, version) in the manifest.

The features themselves are numpy code in the runtime (``runtime.geometry``), so the bundle holds
one graph, ``head.onnx``: (current_features (B, F), goal_features (B, F)) -> logits (B, 3, 3);
with ``lm-export --segmenter SEG.pt`` also ``segmenter.onnx``, the masks' own stage
(``export.segmenter``), run on the robot as ``grounding.source=segmenter``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from export.graphs import HEAD_OUTPUT, export_graph
from export.manifest import build_manifest, publish, stamp_metadata, staging_dir
from export.parity import ParityReport, check_onnx
from export.progress import Progress
from export.sessions import check_session
from export.settings import ExportConfig
from runtime.manifest import HEAD_FILE

#: The head graph's inputs, in order.
GEOMETRY_INPUTS = ("current_features", "goal_features")


def check_geometry_parity(policy, head: Path, settings: ExportConfig) -> ParityReport:
    """onnxruntime against PyTorch on features drawn around the training statistics."""
    rng = np.random.default_rng(settings.parity.seed)
    session = check_session(head, settings.parity.threads)
    mean, std = policy.feature_mean.numpy(), policy.feature_std.numpy()
    size, samples = mean.shape[0], settings.parity.samples
    current = (mean + std * rng.standard_normal((samples, size))).astype(np.float32)
    goal = (mean + std * rng.standard_normal((samples, size))).astype(np.float32)
    ours = session.run(None, {GEOMETRY_INPUTS[0]: current, GEOMETRY_INPUTS[1]: goal})[0]
    single = session.run(None, {GEOMETRY_INPUTS[0]: current[:1], GEOMETRY_INPUTS[1]: goal[:1]})[0]
    with torch.no_grad():
        reference = policy(torch.from_numpy(current), torch.from_numpy(goal)).numpy()
    diff = float(max(np.abs(ours - reference).max(), np.abs(single - reference[:1]).max()))
    agreement = float((ours.argmax(-1) == reference.argmax(-1)).all(-1).mean())
    return ParityReport(samples, diff, settings.parity.max_abs_logit_diff, agreement, None, samples)


def export_geometry_bundle(policy, out_dir: Path, settings: ExportConfig, source: dict[str, Any] | None,
                           progress: Progress, segmenter=None, segmenter_source: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write the geometry bundle into ``out_dir`` through a staging directory; return the manifest."""
    from configs.errors import UserError

    config = policy.config
    spec = config.geometry
    with staging_dir(out_dir) as staging:
        policy.eval()
        example = tuple(torch.zeros(2, spec.size) for _ in GEOMETRY_INPUTS)
        with progress.step(f"exporting {HEAD_FILE} (geometry head, {spec.size} features a side)"):
            head = export_graph(policy, example, GEOMETRY_INPUTS, HEAD_OUTPUT, staging / HEAD_FILE, settings.opset)
        with progress.step("checking the graph with onnx.checker (full shape inference)"):
            stamp_metadata(head, "head", config)
            check_onnx(head)
        with progress.step(f"comparing onnxruntime with PyTorch on {settings.parity.samples} feature pairs"):
            parity = check_geometry_parity(policy, head, settings)
        progress.note(f"max |logit diff| {parity.max_abs_logit_diff:.2e} (limit {parity.tolerance:.0e}), "
                      f"argmax agreement {parity.argmax_agreement:.0%}")
        if not parity.passed:
            raise UserError(f"onnxruntime disagrees with PyTorch, bundle not written: {parity.failure()}")
        graphs, stage = {"head": head}, None
        if segmenter is not None:
            from export.segmenter import export_segmenter

            graphs["segmenter"], stage = export_segmenter(segmenter, staging, settings, segmenter_source or {}, progress)
        with progress.step(f"writing {out_dir}"):
            manifest = build_manifest(config, graphs, settings.opset, parity, source)
            manifest["attention"] = "none"
            manifest["input"] = {"height": config.image_size[0], "width": config.image_size[1], "channels": 1,
                                 "dtype": "bool", "layout": "target masks"}
            manifest["normalization"] = {"scale": 1.0, "mean": [], "std": [], "in_graph": True}
            manifest["tokens"] = {"shape": [spec.size], "dtype": "float32", "layout": "geometry features"}
            manifest["io_names"] = {"head": {"inputs": list(GEOMETRY_INPUTS), "output": HEAD_OUTPUT}}
            manifest["geometry"] = spec.to_dict()
            if stage is not None:
                manifest["segmenter"] = stage
            publish(staging, out_dir, manifest)
        return manifest
