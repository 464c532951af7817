"""Writes a model bundle: exported graphs, their checks, and ``manifest.json``.

Everything is written to a hidden sibling directory first and moved into place only when every
check passed, so a failed export never leaves a half-written bundle that a robot could load.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


from export.calibration import Frames
from export.graphs import export_encoder, export_head
from export.manifest import build_manifest, publish, stamp_metadata, staging_dir
from export.parity import check_onnx, check_parity
from export.progress import Progress
from export.settings import ExportConfig
from export.step_graph import check_step_graphs, has_step_graphs, step_io_names, write_step_graphs
from policy.config import PolicyConfig
from policy.model import NavigationPolicy
from configs.errors import UserError
from runtime.manifest import (ENCODER_FILE, GOAL_FILE, HEAD_FILE, MANIFEST_NAME, STEP_FILE, sha256_file)


PRECISIONS = ("fp32", "int8", "fp16")


def check_output_dir(out_dir: Path) -> None:
    """Refuse a path that is a file, or a directory that holds something other than a bundle."""
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"output {out_dir} is a file: pass a directory path for the bundle")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / MANIFEST_NAME).is_file():
        raise UserError(
            f"output directory {out_dir} already holds files that are not a model bundle: "
            "choose an empty or new directory"
        )


def export_sam2_graphs(sam2: Any, staging: Path, settings: ExportConfig,
                       progress: Progress) -> tuple[dict[str, Path], dict[str, Any]]:
    """Export SAM2's image encoder and box-prompted decoder into ``staging``, checked against
    PyTorch; return the graphs and the manifest's grounding entries."""
    from export.sam2 import export_sam2
    from policy.sam2 import sam2_input_size

    side = sam2_input_size(sam2)
    with progress.step(f"exporting SAM2 ({side}x{side}): image encoder and box-prompted mask decoder"):
        graphs, parity = export_sam2(sam2, staging, settings.opset)
    progress.note(f"SAM2 max |embedding diff| {parity.max_abs_embedding_diff:.2e}, "
                  f"min mask IoU {parity.min_mask_iou:.3f}")
    return graphs, {"sam2_input_size": side, "sam2_parity": parity.to_dict()}


def export_detector_graphs(model: Any, detector: str, staging: Path, settings: ExportConfig, progress: Progress,
                           vocab: Path | None, model_dir: Path | None) -> tuple[dict[str, Path], dict[str, Any]]:
    """Export the ``detector`` kind's graphs and tokenizer into ``staging``; return the graphs and
    the manifest's grounding entries."""
    kind = type(model).__name__
    expected = {"grounding-dino": "GroundingDinoForObjectDetection", "owlv2": "Owlv2ForObjectDetection"}[detector]
    if kind != expected:
        raise UserError(f"the detector is {detector} but --detector-dir holds a {kind}: "
                        f"pass --detector to match the model directory")
    tolerance = settings.grounding.detector_tolerance
    if detector == "owlv2":
        from export.owlv2 import export_owlv2
        from policy.owlv2 import owlv2_input_size, owlv2_text_length
        from runtime.grounded.owlv2 import TOKENIZER_FILE

        side, length = owlv2_input_size(model), owlv2_text_length(model)
        if model_dir is None:
            raise UserError("an OWLv2 detector needs its model directory for the tokenizer: pass --detector-dir")
        with progress.step(f"exporting OWLv2 ({side}x{side}): text tower and image tower, prompts of {length} tokens"):
            graphs, pad_id, parity = export_owlv2(model, Path(model_dir), staging, settings.opset, tolerance)
        progress.note(f"OWLv2 max |logit diff| {parity.max_abs_logit_diff:.2e}, |box diff| {parity.max_abs_box_diff:.2e}")
        return graphs, {"detector": "owlv2", "detector_size": [side, side], "text_length": length, "pad_id": pad_id,
                "tokenizer": TOKENIZER_FILE, "tokenizer_sha256": sha256_file(staging / TOKENIZER_FILE),
                "detector_parity": parity.to_dict()}
    from export.detector import export_grounding_dino
    from runtime.grounded.detector import VOCAB_FILE

    if vocab is None:
        raise UserError("Grounding DINO needs its BERT vocab.txt: pass --detector-vocab or keep it in --detector-dir")
    size, length = settings.grounding.detector_size, settings.grounding.text_length
    with progress.step(f"exporting Grounding DINO ({size[0]}x{size[1]}, prompts of {length} tokens)"):
        path, parity = export_grounding_dino(model, Path(vocab), staging, size, length, settings.opset,
                                          tolerance=tolerance,
                                          min_query_agreement=settings.grounding.detector_min_query_agreement)
    progress.note(f"detector max |box diff| {parity.max_abs_box_diff:.2e}")
    return {"detector": path}, {"detector": "grounding-dino", "detector_size": list(size), "text_length": length,
            "tokenizer": VOCAB_FILE, "tokenizer_sha256": sha256_file(staging / VOCAB_FILE),
            "detector_parity": parity.to_dict()}


def check_precision(precision: str, config: PolicyConfig, calibrated: bool) -> None:
    """Refuse a precision this policy or machine cannot have, before any slow work."""
    from export.quantize import gpu_providers
    from export.settings import DYNAMIC_ENCODERS, STATIC_ENCODERS

    if precision not in PRECISIONS:
        raise UserError(f"precision {precision!r} is not one of {', '.join(PRECISIONS)}")
    if precision == "fp32":
        return
    if config.encoder not in STATIC_ENCODERS + DYNAMIC_ENCODERS:
        raise UserError(f"--precision {precision} applies to ResNet18 and DINOv2 bundles; a {config.encoder} bundle "
                        "is exported in fp32: drop --precision")
    if precision == "fp16" and not gpu_providers():
        raise UserError("--precision fp16 is for the GPU providers (TensorRT, CUDA), which this onnxruntime lacks: "
                        "on CPU fp16 has no fast kernels and runs slower than fp32; use --precision int8 for a CPU")
    if not calibrated:
        raise UserError(f"--precision {precision} needs real frames to calibrate and check on: pass --calibration "
                        "with recorded episodes (lm-run --record, lm-collect) or a folder of images")


def _lower_precision(precision: str, policy: NavigationPolicy, graphs: dict[str, Path], calibration: Frames,
                     settings: ExportConfig, progress: Progress) -> tuple[dict[str, Path], Any]:
    """Swap the checked int8 / fp16 graphs in for the fp32 ones, or refuse with the failed checks."""
    from export.quantize import gpu_providers, lower_precision

    config = policy.config
    providers = gpu_providers()[:1] + ["CPUExecutionProvider"] if precision == "fp16" else None
    with progress.step(f"{precision}: {config.encoder} encoder, checked against fp32 on {calibration.source}"):
        lowered, report = lower_precision(precision, config.encoder, graphs, config.token_shape, calibration,
                                          settings.quantization, settings.parity.threads, providers, policy)
    if report.finetune:
        progress.note(report.finetune)
    progress.note(report.summary())
    if report.note:
        progress.note(report.note)
    if not report.passed:
        raise UserError(f"the {precision} bundle fails its checks, not written: {report.failure()}; {report.remedy()}")
    final = {}
    for role, path in lowered.items():
        target = graphs.get(role, path)  # a new role (the int8 bundle's fp32 fallback) keeps its file
        if path != target or role not in graphs:
            path.replace(target)
            stamp_metadata(target, role, config)
        final[role] = target
    return final, report


def export_bundle(
    policy: NavigationPolicy,
    out_dir: str | Path,
    settings: ExportConfig | None = None,
    source: dict[str, Any] | None = None,
    progress: Progress | None = None,
    sam2: Any = None,
    detector: Any = None,
    detector_vocab: Path | None = None,
    detector_dir: Path | None = None,
    precision: str = "fp32",
    calibration: Frames | None = None,
    segmenter: Any = None,
    segmenter_source: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Export ``policy`` into ``out_dir`` and return the manifest; raise ``UserError`` on any failed check.

    ``sam2`` (a transformers ``Sam2Model``) adds Grounded SAM2's segmentation graphs to a
    gsam2-head bundle, ``detector`` its text-prompted detector, of the kind ``policy.config.detector``
    names: ``GroundingDinoForObjectDetection`` with the ``vocab.txt`` of its text model, or
    ``Owlv2ForObjectDetection`` with the directory holding its tokenizer files. ``segmenter`` (a
    ``policy.segmenter.Segmenter``) gives a geometry bundle its own mask stage.
    """
    settings = settings or ExportConfig()
    out_dir = Path(out_dir)
    config = policy.config
    has_encoder = policy.encoder is not None
    progress = progress or Progress(quiet=True)
    check_output_dir(out_dir)
    check_precision(precision, config, calibrated=calibration is not None)
    if (sam2 is not None or detector is not None) and config.encoder != "gsam2-head":
        raise UserError(f"SAM2 and the detector belong to gsam2-head policies, not to a {config.encoder} one: "
                        "drop --sam2-dir / --detector-dir")
    if segmenter is not None and config.encoder != "geometry":
        raise UserError(f"--segmenter gives a geometry policy its masks, not a {config.encoder} one: drop it")
    if config.encoder == "geometry":
        from export.geometry import export_geometry_bundle

        return export_geometry_bundle(policy, out_dir, settings, source, progress, segmenter, segmenter_source)
    with staging_dir(out_dir) as staging:
        policy.eval()
        graphs: dict[str, Path] = {}
        if has_encoder:
            with progress.step(f"exporting {ENCODER_FILE} ({config.encoder}, {config.image_size[0]}x{config.image_size[1]})"):
                graphs["encoder"] = export_encoder(policy, staging / ENCODER_FILE, settings.opset)
        with progress.step(f"exporting {HEAD_FILE} ({config.attention} attention)"):
            graphs["head"] = export_head(policy, staging / HEAD_FILE, settings.opset)
        with progress.step("checking graphs with onnx.checker (full shape inference)"):
            for role, path in graphs.items():
                stamp_metadata(path, role, config)
                check_onnx(path)
        with progress.step(f"comparing onnxruntime with PyTorch on {settings.parity.samples} random inputs"):
            parity = check_parity(policy, graphs.get("encoder"), graphs["head"], settings.parity)
        progress.note(
            f"max |logit diff| {parity.max_abs_logit_diff:.2e} (limit {parity.tolerance:.0e}), "
            f"argmax agreement {parity.argmax_agreement:.0%}"
            + (f", max |token diff| {parity.max_abs_token_diff:.2e}" if parity.max_abs_token_diff is not None else "")
        )
        if not parity.passed:
            raise UserError(f"onnxruntime disagrees with PyTorch, bundle not written: {parity.failure()}")
        precision_report = None
        if precision != "fp32":
            graphs, precision_report = _lower_precision(precision, policy, graphs, calibration, settings, progress)
        step_check = None
        if has_step_graphs(config, precision_report.head_precision if precision_report else "fp32"):
            with progress.step(f"composing {STEP_FILE} (encoder + head, one run a step) and {GOAL_FILE} (once an episode)"):
                step_graphs = write_step_graphs(policy, graphs["encoder"], staging, settings.opset,
                                                graphs.get("fallback_encoder"))
                for role, path in step_graphs.items():
                    stamp_metadata(path, role, config)
                    check_onnx(path)
                graphs.update(step_graphs)
                step_check = check_step_graphs(config, graphs, settings.parity)
                if "fallback_step" in graphs:
                    fallback = {**graphs, "encoder": graphs["fallback_encoder"], "step": graphs["fallback_step"]}
                    step_check = max(step_check, check_step_graphs(config, fallback, settings.parity))
            progress.note(f"step + goal against encoder + head: max |logit diff| {step_check:.2e}")
        grounding = None
        if sam2 is not None:
            sam2_graphs, grounding = export_sam2_graphs(sam2, staging, settings, progress)
            for role, path in sam2_graphs.items():
                stamp_metadata(path, role, config)
            graphs.update(sam2_graphs)
        if detector is not None:
            detector_graphs, entries = export_detector_graphs(detector, config.detector, staging, settings, progress,
                                                              detector_vocab, detector_dir)
            for role, path in detector_graphs.items():
                stamp_metadata(path, role, config)
            graphs.update(detector_graphs)
            grounding = {**(grounding or {}), **entries}
        with progress.step(f"writing {out_dir}"):
            manifest = build_manifest(config, graphs, settings.opset, parity, source, precision)
            if grounding is not None:
                manifest["grounding"] = grounding
            if precision_report is not None:
                manifest["quantization"] = precision_report.to_dict()
            if step_check is not None:
                manifest["io_names"].update(step_io_names(config))
                manifest["parity"]["step_max_abs_logit_diff"] = step_check
            publish(staging, out_dir, manifest)  # replaces a previous bundle, checked by check_output_dir
        return manifest
