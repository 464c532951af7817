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
from typing import Annotated, Any

from configs.errors import UserError
from configs.loader import build_dataclass, read_text
from configs.schema import In, checked, shown

BUNDLE_FORMAT = "lastmeter.bundle/1"
#: A teacher bundle (``lm-export --teacher``): Grounded SAM2's detector and SAM2 without a policy
#: head. It labels recordings offline (``runtime.grounded.teacher``); no policy loader takes it.
TEACHER_FORMAT = "lastmeter.teacher/1"
MANIFEST_NAME = "manifest.json"
#: A manifest is a few kilobytes; a Grounded SAM2 bundle's vocabulary sits beside it, not in it.
MAX_MANIFEST_BYTES = 4 << 20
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


# -- the schema of what the runtime reads (configs/schema.py rules), checked before any graph opens --
DTYPES = ("float32", "float16", "uint8", "int8", "int32", "int64", "bool")


@dataclass(frozen=True)
@checked("tensor")
class TensorSchema:
    UNKNOWN_KEYS = "ignore"  # keys this runtime does not read are another version's or another stage's
    name: Annotated[str, In(nonempty=True)]
    # Each dimension a size or the name of a dynamic one ("batch").
    shape: tuple[Annotated[int, In(ge=0, le=1_000_000)] | Annotated[str, In(nonempty=True)], ...]
    dtype: Annotated[str, In(choices=DTYPES)]


@dataclass(frozen=True)
@checked("graph")
class GraphSchema:
    UNKNOWN_KEYS = "ignore"
    file: Annotated[str, In(nonempty=True)]
    sha256: Annotated[str, In(hex_digits=64)]
    inputs: Annotated[tuple[TensorSchema, ...], In(nonempty=True)]
    outputs: Annotated[tuple[TensorSchema, ...], In(nonempty=True)]


@dataclass(frozen=True)
@checked("input")
class InputSchema:
    UNKNOWN_KEYS = "ignore"
    height: Annotated[int, In(ge=8, le=8192, unit="px")]
    width: Annotated[int, In(ge=8, le=8192, unit="px")]
    # RGB views (uint8), a Grounded SAM2 head's image features (float32), a geometry bundle's masks
    # (one channel, bool).
    channels: Annotated[int, In(choices=(1, 3))] = 3
    dtype: Annotated[str, In(choices=("uint8", "float32", "bool"))] = "uint8"


@dataclass(frozen=True)
@checked("tokens")
class TokensSchema:
    UNKNOWN_KEYS = "ignore"
    shape: Annotated[tuple[int, ...], In(ge=1, le=1_000_000, each=True, nonempty=True)]


@dataclass(frozen=True)
@checked("normalization")
class NormalizationSchema:
    UNKNOWN_KEYS = "ignore"
    mean: Annotated[tuple[float, ...], In(ge=-1000, le=1000, each=True)]
    std: Annotated[tuple[float, ...], In(gt=0, le=1000, each=True)]


@dataclass(frozen=True)
@checked("manifest")
class ManifestSchema:
    """The keys of manifest.json the runtime reads; the rest (reports, optional stages) is kept raw."""

    UNKNOWN_KEYS = "ignore"

    format: Annotated[str, In(choices=(BUNDLE_FORMAT,))]
    encoder: Annotated[str, In(nonempty=True)]
    attention: Annotated[str, In(nonempty=True)]
    views: Annotated[tuple[str, ...], In(nonempty=True)]
    input: InputSchema
    tokens: TokensSchema
    normalization: NormalizationSchema
    graphs: Annotated[dict[str, GraphSchema], In(nonempty=True)]


#: The manifest keys the schema checks (every other key is optional and read where it is used).
SCHEMA_KEYS = ("format", "encoder", "attention", "views", "input", "tokens", "normalization", "graphs")


def check_agreement(core: ManifestSchema) -> str | None:
    """What the manifest's graphs and its own description disagree on, or None: the image graph's input
    must be views of input.height x input.width, the encoder's output the tokens' shape, and the
    head's tokens one per view."""
    size = [core.input.height, core.input.width, core.input.channels]
    for name in ("encoder", "step"):  # a segmenter takes RGB views of its own size (its section says which)
        graph = core.graphs.get(name)
        views = next((t for t in graph.inputs if t.name == "views"), None) if graph else None
        if views is not None and len(views.shape) == 4 and list(views.shape[1:]) != size:
            return f"graph {name} takes views of {list(views.shape[1:])}, the manifest's input is {size}"
    encoder = core.graphs.get("encoder")
    if encoder is not None and encoder.outputs and encoder.outputs[0].name == "tokens":
        if list(encoder.outputs[0].shape[1:]) != list(core.tokens.shape[1:]):
            return f"graph encoder gives tokens of {list(encoder.outputs[0].shape[1:])}, the manifest says {list(core.tokens.shape[1:])}"
    head = core.graphs.get("head")
    image_encoder = encoder is not None and any(t.name == "views" for t in encoder.inputs)  # one token set a view
    current = next((t for t in head.inputs if t.name == "current_tokens"), None) if head and image_encoder else None
    if current is not None and len(current.shape) > 1 and isinstance(current.shape[1], int) and current.shape[1] != len(core.views):
        return f"graph head takes {current.shape[1]} views' tokens, the manifest names {len(core.views)} views"
    if len(core.normalization.mean) != len(core.normalization.std):
        return f"normalization has {len(core.normalization.mean)} means and {len(core.normalization.std)} stds"
    return None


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
        if fmt == TEACHER_FORMAT:
            raise UserError(f"{source} describes a teacher bundle (a detector and SAM2, no policy head): it labels "
                            "recordings offline (lm-label --teacher DIR) and cannot drive a robot; pass a policy "
                            "bundle (lm-export CKPT)")
        if fmt != BUNDLE_FORMAT:
            raise UserError(
                f"{source} has bundle format {fmt!r} but this lastmeter reads {BUNDLE_FORMAT}: "
                "re-export the checkpoint with this version's lm-export"
            )
        missing = [k for k in SCHEMA_KEYS if k not in data]
        if missing:
            raise UserError(f"{source} is incomplete (no {missing[0]}): re-export the bundle")
        try:
            core = build_dataclass(ManifestSchema, {k: data[k] for k in SCHEMA_KEYS})
        except UserError as exc:
            raise UserError(f"{source} is not a manifest this runtime can trust ({exc}): re-export the bundle") from None
        disagreement = check_agreement(core)
        if disagreement:
            raise UserError(f"{source} disagrees with itself ({disagreement}): re-export the bundle")
        # The runtime reads its graphs' tensors as the manifest wrote them (dicts: name, shape, dtype).
        graphs = {name: GraphSpec(spec["file"], spec["sha256"], spec["inputs"], spec["outputs"])
                  for name, spec in data["graphs"].items()}
        return cls(format=core.format, encoder=core.encoder, attention=core.attention, views=core.views,
                   image_size=(core.input.height, core.input.width), token_shape=core.tokens.shape,
                   mean=core.normalization.mean, std=core.normalization.std, graphs=graphs, raw=data)


def read_manifest(bundle_dir: str | Path) -> Manifest:
    """Read a bundle's manifest, with a one-line error for a missing or malformed one."""
    bundle_dir = Path(bundle_dir)
    return Manifest.from_dict(read_manifest_json(bundle_dir), source=str(bundle_dir / MANIFEST_NAME))


def read_manifest_json(bundle_dir: Path) -> dict[str, Any]:
    """A bundle's ``manifest.json`` as a JSON object, of any format, with a one-line error for a
    missing, oversized or malformed one."""
    if not bundle_dir.exists():
        raise UserError(f"model bundle {bundle_dir} does not exist: export one with lm-export CKPT -o {bundle_dir}")
    path = bundle_dir / MANIFEST_NAME
    if not path.is_file():
        raise UserError(f"{bundle_dir} is not a model bundle (no {MANIFEST_NAME}): pass a directory written by lm-export")
    text = read_text(path, "bundle manifest", MAX_MANIFEST_BYTES, fix="re-export the bundle")
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise UserError(f"{path} is not valid JSON ({str(exc)[:160]}): re-export the bundle") from None
    if not isinstance(data, dict):
        raise UserError(f"{path} does not hold a JSON object: re-export the bundle")
    return data


def verify_bundle(bundle_dir: str | Path) -> Manifest:
    """Read the manifest and check every graph file, and the weights file the graphs share, against its sha256."""
    bundle_dir = Path(bundle_dir)
    manifest = read_manifest(bundle_dir)
    verify_files(bundle_dir, manifest.raw, manifest.graphs)
    return manifest


def verify_files(bundle_dir: Path, raw: dict[str, Any], graphs: dict[str, GraphSpec]) -> None:
    """Check the graph files a manifest names, and the weights file they share, against its sha256s."""
    weights = raw.get("weights")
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
    for name, spec in graphs.items():
        check_bundle_file(bundle_dir, f"{name} graph", spec.file, spec.sha256)


def check_bundle_file(bundle_dir: Path, what: str, file: Any, sha256: str) -> None:
    """A file the manifest names (a graph, a tokenizer): inside the bundle, there, and its sha256."""
    relative = Path(str(file))
    if relative.is_absolute() or ".." in relative.parts or not relative.parts:
        raise UserError(f"{bundle_dir}'s manifest names its {what} {file!r}, outside the bundle: "
                        "a bundle's files lie in its own directory; re-export the bundle")
    path = bundle_dir / relative
    if not path.is_file():
        raise UserError(f"bundle {bundle_dir} lacks its {what} {shown(file)}: re-export the bundle")
    check_sha256(path, sha256)


def check_sha256(path: Path, expected: str) -> None:
    """One line naming the file that the manifest's sha256 does not describe."""
    actual = sha256_file(path)
    if actual != expected:
        raise UserError(f"{path} does not match the manifest (sha256 {actual[:12]}... != {expected[:12]}...): "
                        "the file was changed or damaged, re-export the bundle")
