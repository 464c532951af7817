"""``lm-export CKPT -o BUNDLE``: freeze a policy checkpoint into a checked ONNX model bundle.

``lm-export --teacher --sam2-dir DIR --detector-dir DIR -o TEACHER``: lm-label's teacher alone
(export/teacher.py)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from configs import default_config_path
from configs.loader import load_config, parse_image_size
from configs.errors import UserError, add_debug_flag, run_reporting_errors

log = logging.getLogger("lm-export")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lm-export",
        description="Freeze a lastmeter policy checkpoint into ONNX graphs, check them against "
        "PyTorch, and write a model bundle with a manifest.",
    )
    parser.add_argument("checkpoint", nargs="?",
                        help="a lastmeter.policy/1 checkpoint or a bare state_dict (.pt); none with --teacher")
    parser.add_argument("-o", "--output", help="bundle directory to write (default: CKPT name + '.bundle')")
    parser.add_argument("--teacher", action="store_true",
                        help="write a teacher bundle for lm-label: the detector (--detector-dir) and SAM2 "
                             "(--sam2-dir) alone, no checkpoint and no head; lm-run refuses it")
    arch = parser.add_argument_group("architecture (for bare state_dicts; a checkpoint carries its own)")
    arch.add_argument("--encoder", choices=["resnet18", "dinov2-s", "gsam2-head"])
    arch.add_argument("--attention", choices=["uni", "bi"])
    arch.add_argument("--pooling", choices=["panorama", "view"])
    arch.add_argument("--detector", choices=["grounding-dino", "owlv2"],
                      help="gsam2-head: the text-prompted detector in --detector-dir (default: the checkpoint's)")
    arch.add_argument("--image-size", help="HEIGHTxWIDTH of every view, e.g. 224x224 (also re-sizes a checkpoint)")
    weights = parser.add_argument_group("frozen encoder weights (for checkpoints that do not carry them)")
    weights.add_argument("--resnet-weights", metavar="PATH", help="torchvision resnet18 file, e.g. resnet18-f37072fd.pth")
    weights.add_argument("--dinov2-dir", metavar="PATH", help="local Hugging Face directory of facebook/dinov2-small")
    weights.add_argument("--sam2-dir", metavar="PATH",
                         help="gsam2-head: local Hugging Face directory of facebook/sam2.1-hiera-tiny to add to the bundle")
    weights.add_argument("--detector-dir", metavar="PATH",
                         help="gsam2-head: local Hugging Face directory of IDEA-Research/grounding-dino-tiny "
                         "or google/owlv2-base-patch16-ensemble (with --detector owlv2) to add")
    weights.add_argument("--segmenter", metavar="SEG.pt",
                         help="geometry policies: the category segmenter (lm-train --recipe segmenter) to add as the "
                         "bundle's mask stage (grounding.source=segmenter)")
    weights.add_argument("--detector-vocab", metavar="FILE",
                         help="Grounding DINO's BERT vocab.txt (default: vocab.txt in --detector-dir)")
    quant = parser.add_argument_group("precision")
    quant.add_argument("--precision", choices=["fp32", "int8", "fp16"], default="fp32",
                       help="int8: static QDQ ResNet18 / dynamic int8 DINOv2 encoder, for CPUs; fp16: for TensorRT "
                       "and CUDA only (default fp32)")
    quant.add_argument("--calibration", metavar="DATA",
                       help="int8/fp16: recorded episodes (.mcap file or folder, from lm-run --record or lm-collect) "
                       "or a folder of images, to calibrate on and check against fp32")
    parser.add_argument("--opset", type=int, help="ONNX opset (default from configs/export.yaml)")
    parser.add_argument("--config", metavar="FILE", help="YAML file layered over configs/export.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set parity.samples=16")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    add_debug_flag(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    # Imported here so that `lm-export --help` answers at once, before torch loads.
    from export.bundle import check_output_dir, check_precision, export_bundle
    from export.progress import Progress
    from export.settings import ExportConfig
    from policy.checkpoint import load_checkpoint
    from policy.config import PolicyConfig
    from runtime.manifest import sha256_file

    if args.teacher:
        check_teacher_arguments(args)
    elif not args.checkpoint:
        raise UserError("pass the policy checkpoint to export (lm-export CKPT.pt), or --teacher --sam2-dir DIR "
                        "--detector-dir DIR -o TEACHER for lm-label's teacher")
    settings = load_config(ExportConfig, default_config_path("export"), args.config, args.overrides)
    if args.opset is not None:
        try:
            settings = dataclasses.replace(settings, opset=args.opset)
        except ValueError as exc:
            raise UserError(f"--opset: {exc}") from None
    if args.teacher:
        return run_teacher(args, settings)
    checkpoint = Path(args.checkpoint)
    out_dir = Path(args.output) if args.output else checkpoint.with_suffix(".bundle")
    check_output_dir(out_dir)  # fail before the slow part
    image_size = parse_image_size(args.image_size) if args.image_size else None
    given = {k: v for k, v in {"encoder": args.encoder, "attention": args.attention, "pooling": args.pooling}.items() if v}
    # The image size is applied after loading, so it is checked against the checkpoint's encoder.
    architecture = PolicyConfig(**given) if given else None

    progress = Progress(quiet=args.quiet)
    with progress.step(f"loading {checkpoint}"):
        model, config = load_checkpoint(
            checkpoint,
            config=architecture,
            resnet_weights=args.resnet_weights,
            dinov2_dir=args.dinov2_dir,
            image_size=image_size,
        )
    calibration = None
    if args.calibration and args.precision == "fp32":
        raise UserError("--calibration is for --precision int8 or fp16: add --precision int8, or drop --calibration")
    check_precision(args.precision, config, calibrated=bool(args.calibration))
    if args.calibration:
        from export.calibration import load_frames

        with progress.step(f"reading calibration frames from {args.calibration}"):
            calibration = load_frames(args.calibration, config.views, config.image_size, settings.quantization.samples)
        progress.note(f"{len(calibration)} samples from {calibration.source}")
    sam2 = None
    if args.sam2_dir:
        from policy.sam2 import load_sam2

        with progress.step(f"loading SAM2 from {args.sam2_dir}"):
            sam2 = load_sam2(args.sam2_dir)
    if args.detector:
        if config.encoder != "gsam2-head":
            raise UserError(f"--detector belongs to gsam2-head policies, not to a {config.encoder} one: drop it")
        config = dataclasses.replace(config, detector=args.detector)
        model.config = config
    detector = load_detector(config.detector, args.detector_dir, progress) if args.detector_dir else None
    vocab = detector_vocab(args)
    source = {"checkpoint": str(checkpoint.resolve()), "sha256": sha256_file(checkpoint)}
    segmenter, segmenter_source = None, None
    if args.segmenter:
        from policy.segmenter import load_segmenter

        if config.encoder != "geometry":
            raise UserError(f"--segmenter gives a geometry policy its masks, not a {config.encoder} one: drop it")
        with progress.step(f"loading the segmenter {args.segmenter}"):
            segmenter = load_segmenter(args.segmenter)
        check_distilled(segmenter, args.segmenter, settings.segmenter.min_teacher_iou)
        segmenter_source = {"checkpoint": str(Path(args.segmenter).resolve()), "sha256": sha256_file(args.segmenter)}
    manifest = export_bundle(model, out_dir, settings, source=source, progress=progress, sam2=sam2,
                             detector=detector, detector_vocab=vocab,
                             detector_dir=Path(args.detector_dir) if args.detector_dir else None,
                             precision=args.precision, calibration=calibration, segmenter=segmenter,
                             segmenter_source=segmenter_source)
    parity = manifest["parity"]
    quantization = manifest.get("quantization")
    if quantization:
        from export.quantize import PrecisionReport

        report = PrecisionReport.from_dict(quantization)
        print(f"{args.precision}: feature cosine {report.min_feature_cosine:.4f}, all-three agreement "
              f"{report.all_three_agreement:.1%} on {report.samples} held-out samples{report.fallback_clause()}, "
              f"step p50 / p99 {report.latency_clause()}")
    architecture = (f"object geometry ({config.geometry.size} features a side, spec version {config.geometry.version})"
                    if config.encoder == "geometry" else
                    f"{config.encoder}-{config.attention} ({config.pooling} pooling) at {config.image_size[0]}x{config.image_size[1]}")
    print(
        f"wrote {out_dir} ({args.precision}): {architecture}, "
        f"graphs {', '.join(spec['file'] for spec in manifest['graphs'].values())}"
        f"{weights_clause(manifest.get('weights'))}, parity max |logit diff| {parity['max_abs_logit_diff']:.1e} on {parity['samples']} inputs"
    )
    return 0


def load_detector(kind: str, directory: str, progress):
    """The ``kind`` of text-prompted detector (grounding-dino, owlv2) from its local directory."""
    with progress.step(f"loading {kind} from {directory}"):
        if kind == "owlv2":
            from policy.owlv2 import load_owlv2

            return load_owlv2(directory)
        from policy.grounding_dino import load_grounding_dino

        return load_grounding_dino(directory)


def detector_vocab(args: argparse.Namespace) -> Path | None:
    """Grounding DINO's BERT vocab.txt: --detector-vocab, else the one in --detector-dir."""
    if args.detector_vocab:
        return Path(args.detector_vocab)
    return Path(args.detector_dir) / "vocab.txt" if args.detector_dir else None


#: Options that shape a policy bundle, refused with --teacher (a teacher has no policy).
POLICY_ONLY = (("checkpoint", "CKPT.pt"), ("encoder", "--encoder"), ("attention", "--attention"),
               ("pooling", "--pooling"), ("image_size", "--image-size"), ("resnet_weights", "--resnet-weights"),
               ("dinov2_dir", "--dinov2-dir"), ("segmenter", "--segmenter"), ("calibration", "--calibration"))


def check_teacher_arguments(args: argparse.Namespace) -> None:
    """A teacher bundle needs both models and an output, and nothing that belongs to a policy."""
    given = [flag for name, flag in POLICY_ONLY if getattr(args, name)]
    if given:
        raise UserError(f"--teacher exports the detector and SAM2 alone: drop {given[0]} (a policy bundle with "
                        "--sam2-dir and --detector-dir holds a teacher too)")
    if args.precision != "fp32":
        raise UserError("--teacher writes fp32 graphs only: drop --precision")
    absent = [flag for flag in ("--sam2-dir", "--detector-dir") if not getattr(args, flag[2:].replace("-", "_"))]
    if absent:
        raise UserError(f"a teacher bundle needs {' and '.join(absent)} DIR (local Hugging Face model directories)")
    if not args.output:
        raise UserError("pass -o DIR: where to write the teacher bundle")


def run_teacher(args: argparse.Namespace, settings) -> int:
    """``lm-export --teacher``: load both models from their local directories and write the bundle."""
    from export.bundle import check_output_dir
    from export.progress import Progress
    from export.teacher import export_teacher_bundle
    from policy.sam2 import load_sam2

    out_dir = Path(args.output)
    check_output_dir(out_dir)
    kind = args.detector or "grounding-dino"
    progress = Progress(quiet=args.quiet)
    with progress.step(f"loading SAM2 from {args.sam2_dir}"):
        sam2 = load_sam2(args.sam2_dir)
    detector = load_detector(kind, args.detector_dir, progress)
    source = {"sam2_dir": str(Path(args.sam2_dir).resolve()), "detector_dir": str(Path(args.detector_dir).resolve())}
    manifest = export_teacher_bundle(out_dir, sam2, detector, kind, settings, detector_vocab=detector_vocab(args),
                                     detector_dir=Path(args.detector_dir), source=source, progress=progress)
    print(f"wrote {out_dir}: teacher bundle ({kind} and SAM2, no head), graphs "
          f"{', '.join(spec['file'] for spec in manifest['graphs'].values())}{weights_clause(manifest.get('weights'))}; "
          f"label recordings with lm-label RECORDINGS --teacher {out_dir} --prompt CATEGORY -o LABELS")
    return 0


def weights_clause(weights: dict | None) -> str:
    """How much the shared weights file holds, beside what the graphs would have held inline."""
    if not weights:
        return ""
    return (f" sharing {weights['file']} ({weights['bytes'] / 1e6:.1f} MB, "
            f"{weights['inline_bytes'] / 1e6:.1f} MB had each graph kept its own)")


def check_distilled(segmenter, path: str, min_teacher_iou: float) -> None:
    """The export gate of a distilled segmenter: its held-out IoU against its teacher, named, at
    least ``segmenter.min_teacher_iou``. A segmenter trained on renders has no teacher to meet."""
    teacher = segmenter.training_info.get("teacher")
    if not teacher:
        return
    figure = teacher.get("held_out_teacher_iou")
    if not isinstance(figure, (int, float)) or figure < min_teacher_iou:
        shown = f"{figure:.3f}" if isinstance(figure, (int, float)) else "not recorded"
        raise UserError(f"--segmenter {path}: its IoU against its teacher ({teacher.get('name', 'unknown')}) on "
                        f"{teacher.get('held_out_recordings', '?')} held-out recordings is {shown}, under "
                        f"segmenter.min_teacher_iou {min_teacher_iou}: label more recordings and distil again "
                        "(or --set segmenter.min_teacher_iou=X to accept it)")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="lm-export: %(levelname)s: %(message)s")
    args = build_parser().parse_args(argv)
    return run_reporting_errors("lm-export", lambda: run(args), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
