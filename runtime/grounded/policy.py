"""Grounded SAM2 on the robot: detector -> box choice -> SAM2 -> object-centric tokens -> head.

The same interface as ``Policy`` (``prepare``, ``set_goal``, ``infer``), so the control loop and
its supervisor run it unchanged. The goal views are grounded and encoded once per episode at
``set_goal``; each step then detects the prompt's object in every view, follows the box chosen
the step before, segments it with SAM2 and pools the masked embeddings. ``found`` says whether
the target was seen this step, for the supervisor's ``target_lost`` check; ``last`` keeps the
step's boxes and masks for logging and recording.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort

from drivers.base import target_stream
from runtime.grounded.detector import GroundingDinoDetector, load_tokenizer
from configs.errors import UserError
from runtime.grounded.features import (Detection, ObjectFeatures, choose_box, goal_reached, mask_detection, merge_overlapping,
                               object_features)
from runtime.manifest import Manifest, check_bundle_file, verify_bundle
from runtime.grounded.owlv2 import Owlv2Detector, load_json_tokenizer
from runtime.policy import BundleRunner
from runtime.sessions import open_sessions
from runtime.preprocess import oracle_masks, require_views
from runtime.grounded.sam2 import Sam2Runner
from runtime.settings import GroundingConfig, InferenceConfig

log = logging.getLogger(__name__)

#: The graphs of a Grounded SAM2 bundle, by detector: Grounding DINO is one graph, OWLv2 two towers.
GRAPHS = {"grounding-dino": ("detector", "sam2_encoder", "sam2_decoder", "head"),
          "owlv2": ("detector_text", "detector_image", "sam2_encoder", "sam2_decoder", "head")}


def build_detector(bundle: Path, info: Mapping, sessions: Mapping[str, ort.InferenceSession], grounding: GroundingConfig):
    """The bundle's text-prompted detector, on its sessions, with the tokenizer it was exported with."""
    if info["detector"] == "owlv2":
        return Owlv2Detector(sessions["detector_text"], sessions["detector_image"],
                             load_json_tokenizer(bundle / info["tokenizer"]), int(info["text_length"]),
                             int(info["pad_id"]), grounding.owlv2_threshold)
    return GroundingDinoDetector(sessions["detector"], load_tokenizer(bundle / info["tokenizer"]),
                                 int(info["text_length"]), grounding.box_threshold, grounding.text_threshold)


@dataclass
class Grounding:
    """What one step (or the goal) grounded: the chosen box per view, masks, tokens."""

    boxes: dict[str, Detection | None]
    masks: dict[str, np.ndarray | None]
    features: ObjectFeatures
    detections: dict[str, list[Detection]] = field(default_factory=dict)


class GroundedPolicy(BundleRunner):
    def __init__(self, bundle: Path, manifest: Manifest, sessions: dict[str, ort.InferenceSession],
                 grounding: GroundingConfig) -> None:
        self.bundle, self.manifest, self._sessions, self.config = bundle, manifest, sessions, grounding
        self.detector = build_detector(bundle, manifest.raw["grounding"], sessions, grounding)
        self.sam2 = Sam2Runner(sessions["sam2_encoder"], sessions["sam2_decoder"])
        self.grid = tuple(manifest.token_shape[-2:])
        self._head_inputs = [i.name for i in sessions["head"].get_inputs()]
        self.prompt: str | None = None
        self.goal: Grounding | None = None
        self.last: Grounding | None = None
        self._previous: dict[str, Detection | None] = {}

    @classmethod
    def load(cls, bundle: str | Path, config: InferenceConfig | None = None,
             grounding: GroundingConfig | None = None) -> "GroundedPolicy":
        config = config or InferenceConfig()
        bundle = Path(bundle)
        manifest = verify_bundle(bundle)
        info = manifest.raw.get("grounding") or {}
        graphs = GRAPHS.get(info.get("detector"), GRAPHS["grounding-dino"])
        missing = [g for g in graphs if g not in manifest.graphs] + [k for k in ("detector", "tokenizer") if k not in info]
        if manifest.encoder != "gsam2-head" or missing:
            raise UserError(f"{bundle} is not a complete Grounded SAM2 bundle (missing: {', '.join(missing) or 'grounding stages'}): "
                            "export it with lm-export --sam2-dir DIR --detector-dir DIR")
        check_bundle_file(bundle, "tokenizer", info["tokenizer"], info["tokenizer_sha256"])
        grounding = grounding or GroundingConfig()
        if grounding.source == "segmenter":
            raise UserError(f"{bundle} is a Grounded SAM2 bundle: its masks come from its detector and SAM2, so use "
                            "grounding.source=auto (or detector); the segmenter belongs to geometry bundles")
        sessions = open_sessions(bundle, manifest, graphs, config)
        return cls(bundle, manifest, sessions, grounding)

    @property
    def has_goal(self) -> bool:
        return self.goal is not None

    @property
    def found(self) -> bool:
        """Whether the last step saw the target in any view."""
        return self.last is not None and self.last.features.found

    @property
    def oracle(self) -> bool:
        return self.config.source == "oracle"

    @property
    def streams(self) -> tuple[str, ...]:
        return self.views + (tuple(target_stream(v) for v in self.views) if self.oracle else ())

    def prepare(self, images: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        require_views(images, self.streams)
        return {v: np.ascontiguousarray(images[v]) for v in self.streams}

    def ground(self, views: Mapping[str, np.ndarray], previous: Mapping[str, Detection | None]) -> Grounding:
        names = list(self.views)
        images = [views[v] for v in names]
        if self.oracle:
            return self._ground_oracle(views, names)
        detections = self.detector.detect(images, names)
        boxes = {name: choose_box(merge_overlapping(found, self.config.merge_iou), previous.get(name))
                 for name, found in zip(names, detections)}
        frame = self.sam2.embed(images)
        features, masks = self.sam2.object_features(frame, [None if boxes[n] is None else boxes[n].box for n in names],
                                                    self.grid)
        return Grounding(boxes, dict(zip(names, masks)), features, dict(zip(names, detections)))

    def _ground_oracle(self, views: Mapping[str, np.ndarray], names: list[str]) -> Grounding:
        """The simulator's target masks in place of detector + SAM2 decoder; SAM2 still embeds the views."""
        frame = self.sam2.embed([views[n] for n in names])
        masks = oracle_masks(views, names)
        boxes = {n: None if m is None else mask_detection(m, n) for n, m in masks.items()}
        features = object_features(list(frame.embeddings), [masks[n] for n in names], self.grid)
        return Grounding(boxes, masks, features, {n: [b] if b else [] for n, b in boxes.items()})

    def set_goal(self, goal_views: Mapping[str, np.ndarray], prompt: str | None = None) -> None:
        """Ground and encode the goal views once for this episode; the prompt names the target."""
        if not prompt:
            raise UserError("a Grounded SAM2 bundle needs the target's name: pass --prompt 'green chair'")
        self.prompt = prompt
        self.detector.set_prompt(prompt)
        self.goal = self.ground(self.prepare(goal_views), {})
        if not self.goal.features.found:
            log.warning("the goal views do not show '%s': the policy's goal tokens are empty", prompt)
        self.restart()

    def restart(self) -> None:
        """Follow the goal's boxes again, as at the episode's start."""
        self._previous = dict(self.goal.boxes) if self.goal is not None else {}
        self.last = None

    def infer(self, views: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.goal is None:
            raise RuntimeError("set_goal() must be called before infer()")
        self.last = None  # a step that fails must not leave the previous step's grounding behind
        self.last = self.ground(views, self._previous)
        self._previous = {n: b or self._previous.get(n) for n, b in self.last.boxes.items()}
        return self.run_head(self.last.features, self.goal.features)

    def run_head(self, current: ObjectFeatures, goal: ObjectFeatures) -> np.ndarray:
        """Current and goal object features -> logits (1, 3, 3); boxes too when the head takes them."""
        shape = (1, *self.manifest.token_shape)
        values = [current.tokens.reshape(shape), goal.tokens.reshape(shape), current.box_vector, goal.box_vector]
        return self._sessions["head"].run(None, dict(zip(self._head_inputs, values)))[0]

    def at_goal(self) -> bool:
        """The authors' goal check on the front view (``grounding.goal_check``)."""
        if self.goal is None or self.last is None:
            return False
        goal_box, box = self.goal.boxes.get(self.views[0]), self.last.boxes.get(self.views[0])
        goal_mask, mask = self.goal.masks.get(self.views[0]), self.last.masks.get(self.views[0])
        if goal_box is None or box is None or goal_mask is None or mask is None:
            return False
        return goal_reached(goal_box.box, box.box, goal_mask, mask, self.config.goal_iou, self.config.goal_centre_dx_px)
