"""The target's masks followed over steps: stray blobs dropped, a view's brief miss held.

A segmenter's masks flicker: a view misses the target for a frame, or marks a blob somewhere
else. Fed straight into the geometry features, one false blob moves the target's bearing and
floor point, and three missed frames in a row end the episode (``target_lost``). The thesis
authors' code keeps, each step, the detection closest to the previous one; this does the same
with masks, in the body frame the views share:

- each view's mask is cut into connected components, each with its span of body-frame bearings;
- with a target followed, a component is kept when its span comes within ``gate_deg`` of the
  target's spans of the last step (the target moves a few degrees a step at the loop's speeds);
- with none followed (the first step, the goal views, after the target was lost), a component is
  kept when it is near the largest component's span, or at least ``min_component_share`` of
  its area (a blob far from the target and much smaller is the segmenter's false positive);
- a view whose target vanishes is held at its last mask for up to ``hold_steps`` steps, unless
  that mask was at the image's side edge (the target leaving the view, which it does gradually);
- when nothing is kept or held anywhere, whatever is seen is taken afresh (the target re-found).

With the goal's images (``set_goal``) and each step's (``update(masks, images)``), the tracker
follows one object, not a category (``runtime.instances``): the components are grouped into
objects, the goal's target is the one its front view faces, and each step's is the one that looks
like it (where it was, while it is followed; anywhere, by appearance, when it was lost). Two
objects that look alike with no place to tell them apart are refused (``ambiguous`` says why, and
the robot holds). Without images (``lm-train``'s rollouts) it keeps the largest blob's, as before.

The same code runs in training (``lm-train --recipe``) and on the robot (``GeometryPolicy``), so
the head learns from the masks it will be given. Held steps count as seen for the supervisor's
``target_lost`` check, so a target gone for good ends the episode after ``hold_steps`` +
``safety.max_lost_steps`` steps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from configs.schema import In, checked

from runtime.geometry import GeometrySpec, column_bearings, front_camera
from runtime.instances import Instance, Part, TargetIdentity, group_parts, like_pixels, measure, span_gap


@dataclass(frozen=True)
@checked("tracking")
class TrackingConfig:
    # Follow the target's masks over steps (geometry bundles); false feeds each step's masks as they are.
    enabled: bool = True
    # A component further than gate_deg from the target's span and smaller than this share of the
    # largest component is dropped as a false positive (when no target is followed yet).
    min_component_share: Annotated[float, In(ge=0, le=1)] = 0.2
    # A component is the target's when its bearing span comes within this of the target's (deg).
    gate_deg: Annotated[float, In(gt=0, le=180, unit="deg")] = 20.0
    # Steps a view's vanished mask is held at its last (0 = never).
    hold_steps: Annotated[int, In(ge=0, le=1000, zero="never")] = 2
    # A mask within this share of the image width of a side edge is leaving the view: not held.
    edge_share: Annotated[float, In(ge=0, lt=0.5)] = 0.04
    # Follow the goal's object among others of its category, by place and appearance (false: every
    # chair the segmenter masks near the largest blob counts as the target).
    identity: bool = True
    # Parts in neighbouring views whose bearing spans come within this are one object: a chair
    # across the seam (deg; in one view, parts whose spans lie mostly one inside the other are).
    merge_deg: Annotated[float, In(ge=0, le=30, unit="deg")] = 3.0
    # An object whose appearance distance from the goal's target exceeds this is another object
    # (0: the same histogram of hues and lightness, 1: nothing in common).
    appearance_accept: Annotated[float, In(gt=0, le=1)] = 0.45
    # Two objects within this appearance distance of each other, with nothing else to tell them
    # apart, are ambiguous: the robot holds rather than guess.
    appearance_margin: Annotated[float, In(ge=0, le=1)] = 0.15
    # Parts smaller than this share of a view's pixels are not objects, nor parts of one (the segmenter's specks).
    min_object_share: Annotated[float, In(ge=0, lt=1)] = 0.001
    # An object that does not look like the target is cut to the pixels of the target's own colours
    # (the bins holding at least this share of its histogram) and looked at again: the target where
    # its mask runs into another chair's beside or behind it (0: never cut).
    split_mass: Annotated[float, In(ge=0, lt=1, zero="never cut")] = 0.04


@dataclass
class _ViewTrack:
    mask: np.ndarray
    spans: tuple[Part, ...]
    at_edge: bool
    held: int = 0


def _part(view: str, label: int, stats: np.ndarray, bearings: np.ndarray) -> Part:
    """A component as a ``Part``: its area and body-frame bearing span (from its stats row)."""
    x, width, area = int(stats[cv2.CC_STAT_LEFT]), int(stats[cv2.CC_STAT_WIDTH]), int(stats[cv2.CC_STAT_AREA])
    left, right = float(bearings[x]), float(bearings[x + width - 1])  # bearings fall left to right
    return Part(view, label, area, (left + right) / 2, (left - right) / 2)


def _gap(a: Part, b: Part) -> float:
    """Angle between two bearing spans (0 where they overlap), in radians."""
    return span_gap(a.centre, a.half, b.centre, b.half)


class TargetTracker:
    """Per-episode state: ``reset()`` at each goal, ``update(masks)`` each step, ``select(masks)`` for
    one frame with no history, ``set_goal(masks, images, prompt)`` for the goal views (which also
    fixes the target's identity, where images are given)."""

    def __init__(self, spec: GeometrySpec, config: TrackingConfig | None = None) -> None:
        self.spec, self.config = spec, config or TrackingConfig()
        self._gate = math.radians(self.config.gate_deg)
        self._merge = math.radians(self.config.merge_deg)
        self._views: dict[str, _ViewTrack] = {}
        self.identity: TargetIdentity | None = None
        #: Why this step chose no target although objects of its kind were seen ("" when it did not).
        self.ambiguous = ""
        front = front_camera(spec)
        self._front = (front.view, math.radians(front.yaw_deg)) if front else ("", 0.0)

    def reset(self) -> None:
        self._views = {}
        self.ambiguous = ""

    @property
    def following(self) -> bool:
        return bool(self._views)

    def _components(self, view: str, mask: np.ndarray | None) -> tuple[np.ndarray | None, list[Part]]:
        if mask is None:
            return None, []
        count, labels, stats, _ = cv2.connectedComponentsWithStats(np.asarray(mask, np.uint8), connectivity=8)
        bearings = column_bearings(self.spec, self.spec.camera(view), mask.shape[1])
        return labels, [_part(view, label, stats[label], bearings) for label in range(1, count)]

    def _fresh(self, parts: dict[str, list[Part]]) -> dict[str, list[Part]]:
        """No target followed: the largest component, those near it, and those not much smaller."""
        every = [c for cs in parts.values() for c in cs]
        if not every:
            return parts
        largest = max(every, key=lambda c: c.area)
        floor = self.config.min_component_share * largest.area
        return {v: [c for c in cs if c.area >= floor or _gap(c, largest) <= self._gate] for v, cs in parts.items()}

    def _near_target(self, parts: dict[str, list[Part]]) -> dict[str, list[Part]]:
        spans = [s for track in self._views.values() for s in track.spans]
        return {v: [c for c in cs if any(_gap(c, s) <= self._gate for s in spans)] for v, cs in parts.items()}

    def _split(self, masks: Mapping[str, np.ndarray | None]):
        labelled = {view: self._components(view, masks.get(view)) for view in self.spec.views}
        return {v: lab for v, (lab, _) in labelled.items()}, {v: cs for v, (_, cs) in labelled.items()}

    def _alike(self, choice) -> bool:
        """Whether a choice holds objects, each within the identity's usual acceptance of the target."""
        return bool(choice.instances) and all(
            i.look is not None and self.identity.look.distance(i.look) <= self.identity.accept for i in choice.instances)

    def _cut_by_look(self, found: list[Instance], labels: dict, parts: dict[str, list[Part]],
                     images: Mapping[str, np.ndarray]) -> tuple[list[Instance], dict, dict] | None:
        """``found`` with each object unlike the target cut in two: its pixels of the target's own
        colours and the rest, each a new object (with new labels and parts; the inputs are left as
        they are). None when no object was cut."""
        look, accept = self.identity.look, self.identity.accept
        cut_labels, cut_parts, out, cut = dict(labels), {v: list(cs) for v, cs in parts.items()}, [], False
        for instance in found:
            if instance.look is None or look.distance(instance.look) <= accept or not all(
                    images.get(v) is not None for v in instance.views):
                out.append(instance)
                continue
            pieces: dict[bool, list[Part]] = {True: [], False: []}
            for view in instance.views:
                region = np.isin(labels[view], instance.labels(view))
                like = like_pixels(np.asarray(images[view]), region, look, self.config.split_mass)
                relabelled = cut_labels[view].copy()
                relabelled[region] = 0
                cut_parts[view] = [p for p in cut_parts[view] if p.label not in instance.labels(view)]
                bearings = column_bearings(self.spec, self.spec.camera(view), region.shape[1])
                for side, pixels in ((True, like), (False, region & ~like)):
                    count, comps, stats, _ = cv2.connectedComponentsWithStats(pixels.astype(np.uint8), connectivity=8)
                    for c in range(1, count):
                        if stats[c, cv2.CC_STAT_AREA] < max(1.0, self.config.min_object_share * region.size):
                            continue  # a speck of either side: left out of both
                        label = int(relabelled.max()) + 1
                        relabelled[comps == c] = label
                        part = _part(view, label, stats[c], bearings)
                        pieces[side].append(part)
                        cut_parts[view].append(part)
                cut_labels[view] = relabelled
            for side in (True, False):  # each side's pieces grouped by bearing, as a frame's parts are
                for piece in group_parts(pieces[side], self._merge):
                    measure(piece, cut_labels, images)
                    out.append(piece)
            cut = True
        return (out, cut_labels, cut_parts) if cut else None

    def _masks(self, labels: dict, kept: dict[str, list[Part]], every: dict[str, list[Part]],
               masks: Mapping[str, np.ndarray | None]) -> dict[str, np.ndarray | None]:
        out: dict[str, np.ndarray | None] = {}
        for view in self.spec.views:
            if not kept[view]:
                out[view] = None
            elif len(kept[view]) == len(every[view]):
                out[view] = np.asarray(masks[view], bool)
            else:
                out[view] = np.isin(labels[view], [c.label for c in kept[view]])
        return out

    def instances(self, labels: dict, parts: dict[str, list[Part]],
                  images: Mapping[str, np.ndarray] | None) -> list[Instance]:
        """This frame's objects (components grouped by bearing), each with its appearance."""
        sizes = {v: lab.size for v, lab in labels.items() if lab is not None}
        # specks are left out before grouping: a string of them would join two chairs into one object
        found = group_parts([p for v, ps in parts.items() for p in ps
                             if p.area >= self.config.min_object_share * sizes[v]], self._merge)
        for instance in found:
            measure(instance, labels, images)
        return found

    def _kept(self, instances: tuple[Instance, ...]) -> dict[str, list[Part]]:
        return {v: [p for i in instances for p in i.parts if p.view == v] for v in self.spec.views}

    def select(self, masks: Mapping[str, np.ndarray | None]) -> dict[str, np.ndarray | None]:
        """One frame on its own (no history is read or kept): the target's components by view."""
        if not self.config.enabled:
            return {view: masks.get(view) for view in self.spec.views}
        labels, parts = self._split(masks)
        return self._masks(labels, self._fresh(parts), parts, masks)

    def set_goal(self, masks: Mapping[str, np.ndarray | None], images: Mapping[str, np.ndarray] | None = None,
                 prompt: str | None = None) -> dict[str, np.ndarray | None]:
        """The goal views' target masks; with their images, the target's identity from now on (the
        object the goal pose faces, or the prompt's colour): every other object is left out."""
        self.reset()
        self.identity = None
        if not (self.config.enabled and self.config.identity and images):
            return self.select(masks)
        labels, parts = self._split(masks)
        view, axis = self._front
        self.identity, chosen = TargetIdentity.from_goal(self.instances(labels, parts, images), axis, view, prompt,
                                                         self.config.appearance_accept, self.config.appearance_margin,
                                                         self._gate)
        if chosen is None:
            return self.select(masks)
        return self._masks(labels, self._kept((chosen,)), parts, masks)

    def _identify(self, found: list[Instance], following: bool, labels: dict, parts: dict[str, list[Part]],
                  images: Mapping[str, np.ndarray]) -> dict[str, list[Part]]:
        """The target's parts among this frame's objects (``found``, measured once a step). Where
        none looks like it (or only a lone one, at the leniency kept for one followed object), the
        objects unlike it are cut by its colours and looked at again; a piece chosen replaces its
        object in ``labels`` and ``parts``."""
        if following:
            spans = [s for track in self._views.values() for s in track.spans]
            found = [i for i in found if min(i.gap(s.centre, s.half) for s in spans) <= self._gate]
        choice = self.identity.choose(found, following)
        if not choice.ambiguous and not self._alike(choice) and self.config.split_mass > 0:
            cut = self._cut_by_look(found, labels, parts, images)
            if cut is not None:
                pieces = self.identity.choose(cut[0], following)
                if self._alike(pieces) or (not choice.instances and (pieces.instances or pieces.ambiguous)):
                    choice = pieces
                    labels.update(cut[1])
                    parts.update(cut[2])
        self.ambiguous = choice.ambiguous
        return self._kept(choice.instances)

    def update(self, masks: Mapping[str, np.ndarray | None],
               images: Mapping[str, np.ndarray] | None = None) -> dict[str, np.ndarray | None]:
        """This step's masks by view (None = not found) -> the target's masks, followed from the last
        step; with images and a goal identity, the goal's object only."""
        if not self.config.enabled:
            return {view: masks.get(view) for view in self.spec.views}
        labels, parts = self._split(masks)
        identify = self.identity is not None and bool(images)
        self.ambiguous = ""
        found = self.instances(labels, parts, images) if identify else []
        if identify:
            kept = self._identify(found, self.following, labels, parts, images)
        else:
            kept = self._near_target(parts) if self.following else self._fresh(parts)
        out = self._masks(labels, kept, parts, masks)
        tracks: dict[str, _ViewTrack] = {}
        for view in self.spec.views:
            last = self._views.get(view)
            if out[view] is not None:
                tracks[view] = self._track(out[view], kept[view])
            elif last is not None and not last.at_edge and last.held < self.config.hold_steps:
                out[view] = last.mask
                tracks[view] = _ViewTrack(last.mask, last.spans, last.at_edge, last.held + 1)
        if not tracks and self.following:  # the target is not where it was: take what is seen afresh
            kept = self._identify(found, False, labels, parts, images) if identify else self._fresh(parts)
            out = self._masks(labels, kept, parts, masks)
            tracks = {v: self._track(m, kept[v]) for v, m in out.items() if m is not None}
        self._views = tracks
        return out

    def _track(self, mask: np.ndarray, spans: list[Part]) -> _ViewTrack:
        columns = np.flatnonzero(mask.any(0))
        edge = self.config.edge_share * mask.shape[1]
        return _ViewTrack(mask, tuple(spans), bool(columns[0] < edge or columns[-1] + 1 > mask.shape[1] - edge))
