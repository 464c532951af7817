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

from runtime.detector import GroundingDinoDetector, load_tokenizer
from runtime.errors import UserError
from runtime.grounding import Detection, ObjectFeatures, choose_box, goal_reached, merge_overlapping
from runtime.manifest import Manifest, sha256_file, verify_bundle
from runtime.policy import BundleRunner, open_sessions
from runtime.preprocess import require_views
from runtime.sam2 import Sam2Runner
from runtime.settings import GroundingConfig, InferenceConfig

log = logging.getLogger(__name__)

GRAPHS = ("detector", "sam2_encoder", "sam2_decoder", "head")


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
        info = manifest.raw["grounding"]
        self.detector = GroundingDinoDetector(sessions["detector"], load_tokenizer(bundle / info["vocab"]),
                                              int(info["text_length"]), grounding.box_threshold, grounding.text_threshold)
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
        info = manifest.raw.get("grounding")
        missing = [g for g in GRAPHS if g not in manifest.graphs]
        if manifest.encoder != "gsam2-head" or info is None or missing:
            raise UserError(f"{bundle} is not a complete Grounded SAM2 bundle (missing: {', '.join(missing) or 'grounding'}): "
                            "export it with lm-export --sam2-dir DIR --detector-dir DIR")
        if sha256_file(bundle / info["vocab"]) != info["vocab_sha256"]:
            raise UserError(f"{bundle / info['vocab']} does not match the manifest: re-export the bundle")
        sessions = open_sessions(bundle, manifest, GRAPHS, config)
        return cls(bundle, manifest, sessions, grounding or GroundingConfig())

    @property
    def has_goal(self) -> bool:
        return self.goal is not None

    @property
    def found(self) -> bool:
        """Whether the last step saw the target in any view."""
        return self.last is not None and self.last.features.found

    def prepare(self, images: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        require_views(images, self.views)
        return {v: np.ascontiguousarray(images[v]) for v in self.views}

    def ground(self, views: Mapping[str, np.ndarray], previous: Mapping[str, Detection | None]) -> Grounding:
        names = list(self.views)
        images = [views[v] for v in names]
        detections = self.detector.detect(images, names)
        boxes = {name: choose_box(merge_overlapping(found, self.config.merge_iou), previous.get(name))
                 for name, found in zip(names, detections)}
        frame = self.sam2.embed(images)
        features, masks = self.sam2.object_features(frame, [None if boxes[n] is None else boxes[n].box for n in names],
                                                    self.grid)
        return Grounding(boxes, dict(zip(names, masks)), features, dict(zip(names, detections)))

    def set_goal(self, goal_views: Mapping[str, np.ndarray], prompt: str | None = None) -> None:
        """Ground and encode the goal views once for this episode; the prompt names the target."""
        if not prompt:
            raise UserError("a Grounded SAM2 bundle needs the target's name: pass --prompt 'green chair'")
        self.prompt = prompt
        self.detector.set_prompt(prompt)
        self.goal = self.ground(self.prepare(goal_views), {})
        if not self.goal.features.found:
            log.warning("the goal views do not show '%s': the policy's goal tokens are empty", prompt)
        self._previous = dict(self.goal.boxes)
        self.last = None

    def infer(self, views: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.goal is None:
            raise RuntimeError("set_goal() must be called before infer()")
        self.last = None  # a step that fails must not leave the previous step's grounding behind
        self.last = self.ground(views, self._previous)
        self._previous = {n: b or self._previous.get(n) for n, b in self.last.boxes.items()}
        shape = (1, *self.manifest.token_shape)
        current, goal = self._head_inputs
        return self._sessions["head"].run(None, {current: self.last.features.tokens.reshape(shape),
                                                 goal: self.goal.features.tokens.reshape(shape)})[0]

    def at_goal(self) -> bool:
        """The authors' goal check on the front view (``grounding.goal_check``)."""
        if self.goal is None or self.last is None:
            return False
        goal_box, box = self.goal.boxes.get(self.views[0]), self.last.boxes.get(self.views[0])
        goal_mask, mask = self.goal.masks.get(self.views[0]), self.last.masks.get(self.views[0])
        if goal_box is None or box is None or goal_mask is None or mask is None:
            return False
        return goal_reached(goal_box.box, box.box, goal_mask, mask, self.config.goal_iou, self.config.goal_centre_dx_px)
