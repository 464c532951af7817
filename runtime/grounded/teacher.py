"""A teacher: Grounded SAM2's text-prompted detector and SAM2, without the policy head.

It masks the prompt's category in a robot's recorded views offline, for distilling the small
segmenter (``lm-label``, training/labels.py); at some 24 s a step on two cores it cannot drive a
robot. Two kinds of bundle hold one:

- a teacher bundle (``lm-export --teacher --sam2-dir DIR --detector-dir DIR``, format
  ``lastmeter.teacher/1``): the detector's and SAM2's graphs alone, so labelling needs no policy
  checkpoint; every policy loader refuses it by name (``runtime.manifest``);
- a whole Grounded SAM2 policy bundle (``lm-export HEAD.pt --sam2-dir ... --detector-dir ...``),
  whose head is not opened.

Both are checked here the same way: the grounding entries through one schema, every graph and the
tokenizer against their sha256.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np

from configs.errors import UserError
from configs.loader import build_dataclass
from configs.schema import In, checked
from runtime.manifest import (MANIFEST_NAME, TEACHER_FORMAT, GraphSchema, GraphSpec, check_bundle_file,
                              read_manifest_json, verify_bundle, verify_files)
from runtime.settings import GroundingConfig, InferenceConfig

#: A teacher's graphs, by detector: Grounding DINO is one graph, OWLv2 two towers.
TEACHER_GRAPHS = {"grounding-dino": ("detector", "sam2_encoder", "sam2_decoder"),
                  "owlv2": ("detector_text", "detector_image", "sam2_encoder", "sam2_decoder")}

EXPORT_HINT = "lm-export --teacher --sam2-dir DIR --detector-dir DIR -o TEACHER"


@dataclass(frozen=True)
@checked("grounding")
class TeacherGroundingSchema:
    """The manifest's ``grounding`` entries a teacher reads (lm-export writes them with the detector)."""

    UNKNOWN_KEYS = "ignore"  # parities and sizes: reports, read where they are shown
    detector: Annotated[str, In(choices=tuple(TEACHER_GRAPHS))]
    tokenizer: Annotated[str, In(nonempty=True)]
    tokenizer_sha256: Annotated[str, In(hex_digits=64)]
    text_length: Annotated[int, In(ge=1, le=4096)]
    pad_id: Annotated[int, In(ge=0, le=10_000_000)] = 0


@dataclass(frozen=True)
@checked("teacher manifest")
class TeacherManifestSchema:
    UNKNOWN_KEYS = "ignore"
    format: Annotated[str, In(choices=(TEACHER_FORMAT,))]
    grounding: TeacherGroundingSchema
    graphs: Annotated[dict[str, GraphSchema], In(nonempty=True)]


@dataclass(frozen=True)
class TeacherManifest:
    """What opens a teacher's sessions (``runtime.sessions.open_sessions`` reads ``graphs`` and
    ``precision``), and which kind of bundle it came from."""

    graphs: dict[str, GraphSpec]
    raw: dict[str, Any]
    grounding: TeacherGroundingSchema
    kind: str  # "teacher bundle" or "Grounded SAM2 policy bundle"

    @property
    def precision(self) -> str:
        return "fp32"

    @property
    def detector(self) -> str:
        return self.grounding.detector


def verify_teacher(bundle: str | Path) -> TeacherManifest:
    """Read and check a teacher bundle, or the teacher inside a Grounded SAM2 policy bundle;
    refuse anything else in one line."""
    bundle = Path(bundle)
    data = read_manifest_json(bundle)
    source = bundle / MANIFEST_NAME
    if data.get("format") == TEACHER_FORMAT:
        missing = [k for k in ("grounding", "graphs") if k not in data]
        if missing:
            raise UserError(f"{source} is incomplete (no {missing[0]}): re-export the teacher ({EXPORT_HINT})")
        try:
            core = build_dataclass(TeacherManifestSchema, {k: data[k] for k in ("format", "grounding", "graphs")})
        except UserError as exc:
            raise UserError(f"{source} is not a teacher manifest this lastmeter can trust ({exc}): re-export the "
                            f"teacher ({EXPORT_HINT})") from None
        graphs = {name: GraphSpec(spec["file"], spec["sha256"], spec["inputs"], spec["outputs"])
                  for name, spec in data["graphs"].items()}
        verify_files(bundle, data, graphs)
        manifest = TeacherManifest(graphs, data, core.grounding, "teacher bundle")
    else:
        policy = verify_bundle(bundle)
        if policy.encoder != "gsam2-head" or not isinstance(policy.raw.get("grounding"), dict):
            raise UserError(f"{bundle} is a {policy.encoder} bundle, not a teacher: a teacher is a Grounded SAM2 "
                            f"bundle ({EXPORT_HINT})")
        try:
            grounding = build_dataclass(TeacherGroundingSchema, policy.raw["grounding"], "grounding")
        except UserError as exc:
            raise UserError(f"{source}'s Grounded SAM2 stages cannot label ({exc}): re-export the bundle with "
                            "lm-export --sam2-dir DIR --detector-dir DIR") from None
        manifest = TeacherManifest(policy.graphs, policy.raw, grounding, "Grounded SAM2 policy bundle")
    absent = [g for g in TEACHER_GRAPHS[manifest.detector] if g not in manifest.graphs]
    if absent:
        raise UserError(f"{bundle} lacks the teacher's {', '.join(absent)} graph{'s' * (len(absent) > 1)}: "
                        f"re-export it ({EXPORT_HINT})")
    check_bundle_file(bundle, "tokenizer", manifest.grounding.tokenizer, manifest.grounding.tokenizer_sha256)
    return manifest


class Teacher:
    """The detector and SAM2 of a teacher (or policy) bundle on onnxruntime, prompted once: each
    view's mask of every box the detector finds (overlapping boxes merged), and the best box's score."""

    def __init__(self, bundle: str | Path, prompt: str, grounding: GroundingConfig | None = None,
                 inference: InferenceConfig | None = None) -> None:
        from runtime.grounded.policy import build_detector
        from runtime.grounded.sam2 import Sam2Runner
        from runtime.sessions import open_sessions

        bundle = Path(bundle)
        self.manifest = verify_teacher(bundle)
        self.grounding = grounding or GroundingConfig()
        sessions = open_sessions(bundle, self.manifest, TEACHER_GRAPHS[self.manifest.detector],
                                 inference or InferenceConfig())
        checked = {**self.manifest.raw["grounding"], **asdict(self.manifest.grounding)}  # pad_id's default too
        self.detector = build_detector(bundle, checked, sessions, self.grounding)
        self.sam2 = Sam2Runner(sessions["sam2_encoder"], sessions["sam2_decoder"])
        self.detector.set_prompt(prompt)

    def masks(self, images: list[np.ndarray], names: list[str]) -> dict[str, tuple[np.ndarray, float]]:
        """RGB views (H, W, 3) uint8 by name -> (mask (H, W) bool, the best box's score; 0 where none)."""
        from runtime.grounded.features import merge_overlapping

        detections = self.detector.detect(images, names)
        frame = self.sam2.embed(images)
        out = {}
        for i, (name, found) in enumerate(zip(names, detections)):
            boxes = merge_overlapping(found, self.grounding.merge_iou)
            mask = np.zeros(images[i].shape[:2], bool)
            for box in boxes:
                mask |= self.sam2.segment(frame, i, box.box)[0]
            out[name] = (mask, max((float(b.score) for b in boxes), default=0.0))
        return out
