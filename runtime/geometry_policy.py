"""The object-geometry bundle on the robot: target masks -> geometry features -> head.onnx.

The same interface as ``Policy`` (``prepare``, ``set_goal``, ``infer``), so the control loop and
its supervisor run it unchanged. The masks come from ``grounding.source``: ``segmenter`` (and
``auto``, where the bundle has one) runs the bundle's category segmenter on the camera views
(``runtime.segmenter``); ``oracle`` takes the mock's segmentation streams (``<view>_target``); a
bundle without a segmenter refuses the other sources at load with a one-line reason. The
masks, from either, are followed over steps
(``runtime.target_track``: stray blobs dropped, a view's brief miss held) before the features.
``found`` says whether the step saw the target (a held view counts), for the supervisor's
``target_lost`` check. The tracker is given the views' images too, so that among several objects
of the target's category it follows the one the goal views show (``runtime.instances``);
``hold_reason`` says when it could not tell which (the loop holds the robot). A step whose masks
give no target looks closer (``closer_look``: each view's horizon band magnified), so a chair a
few pixels tall at the start is found. When the head
decides to stop, ``runtime.alignment`` compares the views with the goal views and turns or steps
until they agree before the stop goes through.
"""

from __future__ import annotations

import dataclasses
import logging

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnxruntime as ort

from configs.errors import UserError
from drivers.base import target_stream
from runtime.alignment import AlignmentConfig, FinalAlignment
from runtime.geometry import (
    GEOMETRY_VERSION,
    GeometrySpec,
    any_found,
    geometry_features,
    horizon_row,
)
from runtime.manifest import Manifest, verify_bundle
from runtime.policy import BundleRunner
from runtime.preprocess import oracle_masks, require_views
from runtime.segmenter import SegmenterStage
from runtime.sessions import open_sessions
from runtime.settings import GroundingConfig, InferenceConfig
from runtime.target_track import TargetTracker, TrackingConfig

log = logging.getLogger(__name__)


def decided(classes: tuple[int, int, int]) -> np.ndarray:
    """Logits (3, 3) that decide ``classes`` beyond doubt (the alignment's, in the head's place)."""
    logits = np.zeros((3, 3), np.float32)
    logits[np.arange(3), list(classes)] = 12.0
    return logits


class ViewMasks(dict):
    """Each view's mask (None where empty), with the images they were cut from (``images``: the
    final alignment reads them, and where the masks are a category's (``category``, the
    segmenter's), the tracker reads the objects' appearance from them)."""

    def __init__(self, masks: Mapping[str, np.ndarray | None], images: Mapping[str, np.ndarray],
                 category: bool) -> None:
        super().__init__(masks)
        self.images, self.category = images, category

    @property
    def to_identify(self) -> Mapping[str, np.ndarray] | None:
        """The images the tracker tells objects apart by; None for the simulator's masks, which
        are the target's alone."""
        return self.images if self.category else None


def read_geometry_spec(manifest: Manifest, bundle: Path) -> GeometrySpec:
    """The bundle's feature specification, refused when this runtime computes another version."""
    data = manifest.raw.get("geometry")
    if not isinstance(data, dict):
        raise UserError(f"{bundle} is a geometry bundle without its feature specification: re-export it with lm-export")
    if data.get("version") != GEOMETRY_VERSION:
        raise UserError(f"{bundle} was exported for geometry features version {data.get('version')!r}, this lastmeter "
                        f"computes version {GEOMETRY_VERSION}: re-export the checkpoint with this lm-export")
    try:
        return GeometrySpec.from_dict(data)
    except (UserError, ValueError, TypeError) as exc:
        raise UserError(f"{bundle}'s geometry specification is invalid ({exc}): re-export the bundle") from None


class GeometryPolicy(BundleRunner):
    def __init__(self, bundle: Path, manifest: Manifest, sessions: dict[str, ort.InferenceSession],
                 spec: GeometrySpec, grounding: GroundingConfig, tracking: TrackingConfig | None = None,
                 alignment: AlignmentConfig | None = None) -> None:
        self.bundle, self.manifest, self._sessions, self.spec, self.config = bundle, manifest, sessions, spec, grounding
        self.tracker = TargetTracker(spec, tracking)
        self.alignment = FinalAlignment(spec, alignment)
        self.segmenter = (SegmenterStage(sessions["segmenter"], manifest.raw["segmenter"], grounding.segmenter_threshold,
                                         grounding.segmenter_min_pixels) if "segmenter" in sessions else None)
        self._inputs = tuple(manifest.raw["io_names"]["head"]["inputs"])
        self.prompt: str | None = None
        self.goal: np.ndarray | None = None
        self.last_features: np.ndarray | None = None
        self.masks: dict[str, np.ndarray | None] = {}
        self._said = ""

    @classmethod
    def load(cls, bundle: str | Path, config: InferenceConfig | None = None,
             grounding: GroundingConfig | None = None, tracking: TrackingConfig | None = None,
             alignment: AlignmentConfig | None = None) -> "GeometryPolicy":
        config, grounding, bundle = config or InferenceConfig(), grounding or GroundingConfig(), Path(bundle)
        manifest = verify_bundle(bundle)
        if manifest.encoder != "geometry" or "head" not in manifest.graphs:
            raise UserError(f"{bundle} is not a geometry bundle: export a geometry checkpoint with lm-export")
        spec = read_geometry_spec(manifest, bundle)
        has_segmenter = "segmenter" in manifest.graphs
        if has_segmenter and not isinstance(manifest.raw.get("segmenter"), dict):
            raise UserError(f"{bundle} has a segmenter graph without its manifest entry: re-export it with lm-export --segmenter")
        source = grounding.source
        if source == "detector" or (source in ("auto", "segmenter") and not has_segmenter):
            stage = "its segmenter" if has_segmenter else "none of its own"
            raise UserError(f"{bundle} is a geometry bundle whose mask stage is {stage}, so grounding.source={source} "
                            "has no masks to give it: " + ("use grounding.source=segmenter (or auto)" if has_segmenter else
                                                           "export it with lm-export CKPT --segmenter SEG.pt, or on the "
                                                           "mock run it with --set grounding.source=oracle"))
        if source == "auto":
            grounding = replace(grounding, source="segmenter")
        graphs = ("segmenter", "head") if grounding.source == "segmenter" else ("head",)
        return cls(bundle, manifest, open_sessions(bundle, manifest, graphs, config), spec, grounding, tracking, alignment)

    @property
    def oracle(self) -> bool:
        return self.config.source == "oracle"

    @property
    def streams(self) -> tuple[str, ...]:
        return self.views + (tuple(target_stream(v) for v in self.views) if self.oracle else ())

    @property
    def has_goal(self) -> bool:
        return self.goal is not None

    @property
    def found(self) -> bool:
        """Whether the last step saw the target in any view."""
        return self.last_features is not None and any_found(self.last_features)

    def prepare(self, images: Mapping[str, np.ndarray]) -> dict[str, np.ndarray | None]:
        """The camera streams -> each view's boolean target mask (None where it is empty): the
        simulator's (oracle) or the bundle's segmenter's."""
        require_views(images, self.streams)
        masks = self.segmenter.masks(images, self.views) if self.segmenter is not None else oracle_masks(images, self.views)
        return ViewMasks(masks, {view: images[view] for view in self.views}, category=self.segmenter is not None)

    def features(self, masks: Mapping[str, np.ndarray | None]) -> np.ndarray:
        return geometry_features(masks, self.spec)

    def set_goal(self, goal_views: Mapping[str, np.ndarray], prompt: str | None = None) -> None:
        """The goal views' features, once per episode (their masks' stray blobs dropped, as each step's)."""
        self.prompt = prompt
        if self.segmenter is not None:
            self.segmenter.set_prompt(prompt)
        masks = self.prepare(goal_views)
        target = self.tracker.set_goal(masks, masks.to_identify, prompt)
        self.goal = self.features(target)
        self.alignment.set_goal(masks.images, target)
        if not any_found(self.goal):
            raise UserError("the goal views do not show the target: pick goal views in which it is visible")
        identity = self.tracker.identity
        if identity is not None and identity.note and identity.note != self._said:  # said once, not every episode
            log.info("%s", identity.note)
            self._said = identity.note
        self.restart()

    def use_cameras(self, cameras) -> None:
        """Compute the features with these cameras (the robot's own calibration, one per view the
        bundle has) from the next goal on: the feature layout stays the bundle's."""
        if tuple(c.view for c in cameras) != self.spec.views:
            raise UserError(f"the robot's cameras {', '.join(c.view for c in cameras)} are not the bundle's "
                            f"{', '.join(self.spec.views)}")
        self.spec = dataclasses.replace(self.spec, cameras=tuple(cameras))
        self.tracker = TargetTracker(self.spec, self.tracker.config)
        self.alignment = FinalAlignment(self.spec, self.alignment.config)
        self.goal = None

    @property
    def hold_reason(self) -> str:
        """Why the last step could not tell the target from other objects of its kind ("" if it could)."""
        return self.tracker.ambiguous

    def restart(self) -> None:
        self.last_features = None
        self.tracker.reset()
        self.alignment.reset()

    def infer(self, masks: Mapping[str, np.ndarray | None]) -> np.ndarray:
        if self.goal is None:
            raise RuntimeError("set_goal() must be called before infer()")
        self.last_features = None
        images = getattr(masks, "images", None)
        self.masks = self.tracker.update(masks, getattr(masks, "to_identify", None))
        if self._look_closer(masks):
            masks = self.closer_look(masks)
            self.masks = self.tracker.update(masks, masks.to_identify)  # the first update left nothing followed
        current = self.features(self.masks)
        self.last_features = current
        logits = self.run_head(current, self.goal)
        if images is None or logits.shape[0] != 1:
            return logits
        head = tuple(int(c) for c in logits[0].argmax(-1))
        said = self.alignment.status
        chosen = self.alignment.step(images, self.masks, head)
        if self.alignment.status != said and not self.alignment.status.startswith("aligning"):
            log.info("%s", self.alignment.status)
        if chosen is None or chosen == head:
            return logits
        return decided(chosen)[None]

    def _look_closer(self, masks: Mapping[str, np.ndarray | None]) -> bool:
        """Whether this step's segmenter masks gave no target (nor an ambiguity) and a closer look is on."""
        return (self.segmenter is not None and self.config.segmenter_zoom > 0 and isinstance(masks, ViewMasks)
                and masks.category and not self.tracker.ambiguous and all(m is None for m in self.masks.values()))

    def closer_look(self, masks: ViewMasks) -> ViewMasks:
        """The step's masks with what the segmenter finds in each view's horizon band magnified
        (``SegmenterStage.closer_look``) added: the tracker then chooses among both."""
        images = masks.images
        rows = {view: horizon_row(self.spec.camera(view), *np.asarray(images[view]).shape[:2]) for view in self.views}
        closer = self.segmenter.closer_look(images, self.views, rows, self.config.segmenter_zoom)
        joined = {view: closer[view] if masks.get(view) is None else
                  (masks[view] if closer[view] is None else masks[view] | closer[view]) for view in self.views}
        return ViewMasks(joined, images, category=True)

    def run_head(self, current: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Features (F,) or (B, F) of both sides -> logits (B, 3, 3)."""
        feeds = {self._inputs[0]: np.atleast_2d(current).astype(np.float32),
                 self._inputs[1]: np.atleast_2d(goal).astype(np.float32)}
        return self._sessions["head"].run(None, feeds)[0]

    def at_goal(self) -> bool:
        return False
