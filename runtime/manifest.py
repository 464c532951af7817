"""The bundle contract: ``manifest.json`` beside ``encoder.onnx`` and ``head.onnx``.

``lm-export`` writes it and the runtime refuses any bundle whose manifest or graphs do not
match it, so a robot never runs a model with the wrong preprocessing, view order or weights.
Both sides import this module; it needs only the standard library.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from configs.errors import UserError

BUNDLE_FORMAT = "lastmeter.bundle/1"
MANIFEST_NAME = "manifest.json"
ENCODER_FILE = "encoder.onnx"
HEAD_FILE = "head.onnx"
# The same policy split for one session run a step (image-encoder bundles; see export/step_graph.py).
GOAL_FILE = "goal.onnx"
STEP_FILE = "step.onnx"
# An int8 bundle's fp32 encoder (and step graph), stepped where the int8 decision is a near tie.
FALLBACK_ENCODER_FILE = "encoder.fp32.onnx"
FALLBACK_STEP_FILE = "step.fp32.onnx"
# The graphs' large tensors, each distinct one stored once (ONNX external data; export/weights.py).
WEIGHTS_FILE = "weights.bin"

#: What the three heads' classes mean: class k moves by ACTION_SIGNS[k] along its axis.
ACTION_HEADS = ("x", "y", "yaw")
ACTION_SIGNS = (-1, 0, 1)
STOP_ACTION = (1, 1, 1)


def action_table() -> dict[str, Any]:
    """The action table stored in every manifest."""
    return {
        "heads": list(ACTION_HEADS),
        "class_to_sign": list(ACTION_SIGNS),
        "class_names": ["negative", "none", "positive"],
        "stop": list(STOP_ACTION),
    }


def sha256_file(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class GraphSpec:
    """One ONNX graph of the bundle, with the inputs and outputs the runtime relies on."""

    file: str
    sha256: str
    inputs: list[dict[str, Any]]
    outputs: list[dict[str, Any]]


@dataclass(frozen=True)
class Manifest:
    """The parts of ``manifest.json`` the runtime reads; ``raw`` holds the whole document."""

    format: str
    encoder: str
    attention: str
    views: tuple[str, ...]
    image_size: tuple[int, int]
    token_shape: tuple[int, ...]
    mean: tuple[float, ...]
    std: tuple[float, ...]
    graphs: dict[str, GraphSpec]
    raw: dict[str, Any]

    @property
    def precision(self) -> str:
        """fp32, int8 (quantized encoder) or fp16 (for TensorRT / CUDA); bundles before precisions are fp32."""
        return str(self.raw.get("precision", "fp32"))

    @property
    def fallback_margin(self) -> float:
        """An int8 bundle's near-tie margin below which its fp32 fallback steps instead (0 = none)."""
        if "fallback_encoder" not in self.graphs:
            return 0.0
        return float((self.raw.get("quantization") or {}).get("fallback_margin", 0.0))

    def precision_note(self, fallback_open: bool) -> str | None:
        """What lm-export measured of a lower-precision bundle's step, for lm-run's start-up: the share
        of held-out samples that stepped the fp32 fallback, and each mode's p50 / p99 (None for fp32)."""
        report = self.raw.get("quantization") or {}
        if self.precision == "fp32" or not report:
            return None
        p50, p99 = report.get("latency_ms", {}), report.get("latency_p99_ms", {})

        def timing(key: str, what: str) -> str:
            if key not in p50:
                return ""
            return f"{what} {p50[key]:.1f}" + (f" / {p99[key]:.1f}" if key in p99 else "") + " ms"

        low, samples = self.precision, report.get("samples", 0)
        times = ", ".join(filter(None, (timing(low, f"{low} as it steps"), timing(f"{low}_alone", f"{low} alone"),
                                        timing("fp32", "fp32"))))
        where = f"at export on {samples} held-out samples (step p50 / p99: {times})" if times else \
            f"at export on {samples} held-out samples"
        if self.fallback_margin and fallback_open:
            return (f"{low} bundle with an fp32 fallback for near ties (margin {self.fallback_margin:g}): expect about "
                    f"{report.get('fallback_rate', 0.0):.1%} of steps to run fp32 as well, as measured {where}")
        if self.fallback_margin:
            alone = report.get("alone_agreement")
            agreement = f", agreeing with fp32 on {alone:.1%} of them" if alone is not None else ""
            return f"{low} bundle stepped alone (inference.int8_fallback=false){agreement}, measured {where}"
        return f"{low} bundle without an fp32 fallback: no step runs fp32, measured {where}"

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "manifest") -> "Manifest":
        fmt = data.get("format")
        if fmt != BUNDLE_FORMAT:
            raise UserError(
                f"{source} has bundle format {fmt!r} but this lastmeter reads {BUNDLE_FORMAT}: "
                "re-export the checkpoint with this version's lm-export"
            )
        try:
            if not isinstance(data["graphs"], dict) or not all(isinstance(v, dict) for v in data["graphs"].values()):
                raise TypeError("graphs must map each graph's name to its file and sha256")
            graphs = {name: GraphSpec(**spec) for name, spec in data["graphs"].items()}
            return cls(
                format=fmt,
                encoder=data["encoder"],
                attention=data["attention"],
                views=tuple(data["views"]),
                image_size=(int(data["input"]["height"]), int(data["input"]["width"])),
                token_shape=tuple(int(v) for v in data["tokens"]["shape"]),
                mean=tuple(float(v) for v in data["normalization"]["mean"]),
                std=tuple(float(v) for v in data["normalization"]["std"]),
                graphs=graphs,
                raw=data,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{source} is incomplete ({type(exc).__name__}: {exc}): re-export the bundle") from None


def read_manifest(bundle_dir: str | Path) -> Manifest:
    """Read a bundle's manifest, with a one-line error for a missing or malformed one."""
    bundle_dir = Path(bundle_dir)
    if not bundle_dir.exists():
        raise UserError(f"model bundle {bundle_dir} does not exist: export one with lm-export CKPT -o {bundle_dir}")
    path = bundle_dir / MANIFEST_NAME
    if not path.is_file():
        raise UserError(f"{bundle_dir} is not a model bundle (no {MANIFEST_NAME}): pass a directory written by lm-export")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UserError(f"{path} is not valid JSON ({exc}): re-export the bundle") from None
    if not isinstance(data, dict):
        raise UserError(f"{path} does not hold a JSON object: re-export the bundle")
    return Manifest.from_dict(data, source=str(path))


def verify_bundle(bundle_dir: str | Path) -> Manifest:
    """Read the manifest and check every graph file, and the weights file the graphs share, against its sha256."""
    bundle_dir = Path(bundle_dir)
    manifest = read_manifest(bundle_dir)
    weights = manifest.raw.get("weights")
    if weights is None and (bundle_dir / WEIGHTS_FILE).exists():
        raise UserError(f"{bundle_dir} has a {WEIGHTS_FILE} that its manifest does not describe: re-export the bundle")
    if weights is not None:  # bundles before 2026-12-20 keep their weights inside each graph
        if not isinstance(weights, dict) or weights.get("file") != WEIGHTS_FILE or "sha256" not in weights:
            raise UserError(f"{bundle_dir}'s manifest describes its weights as {weights!r}, not as "
                            f"{WEIGHTS_FILE} with its sha256: re-export the bundle")
        path = bundle_dir / WEIGHTS_FILE
        if not path.is_file():
            raise UserError(f"bundle {bundle_dir} lacks {WEIGHTS_FILE}, the weights its graphs share: "
                            "copy the whole bundle directory, or re-export the bundle")
        check_sha256(path, weights["sha256"])
    for name, spec in manifest.graphs.items():
        relative = Path(str(spec.file))
        if relative.is_absolute() or ".." in relative.parts or not relative.parts:
            raise UserError(f"{bundle_dir}'s manifest names its {name} graph {spec.file!r}, outside the bundle: "
                            "a bundle's graphs lie in its own directory; re-export the bundle")
        path = bundle_dir / relative
        if not path.is_file():
            raise UserError(f"bundle {bundle_dir} lacks its {name} graph {spec.file}: re-export the bundle")
        check_sha256(path, spec.sha256)
    return manifest


def check_sha256(path: Path, expected: str) -> None:
    """One line naming the file that the manifest's sha256 does not describe."""
    actual = sha256_file(path)
    if actual != expected:
        raise UserError(f"{path} does not match the manifest (sha256 {actual[:12]}... != {expected[:12]}...): "
                        "the file was changed or damaged, re-export the bundle")
