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

from runtime.geometry import GeometrySpec, column_bearings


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



@dataclass(frozen=True)
class Component:
    """One connected blob of a view's mask: its label, area and span of body bearings (rad)."""

    label: int
    area: int
    centre: float
    half: float


@dataclass
class _ViewTrack:
    mask: np.ndarray
    spans: tuple[Component, ...]
    at_edge: bool
    held: int = 0


def _gap(a: Component, b: Component) -> float:
    """Angle between two bearing spans (0 where they overlap), in radians."""
    apart = abs((a.centre - b.centre + math.pi) % (2 * math.pi) - math.pi)
    return max(0.0, apart - a.half - b.half)


class TargetTracker:
    """Per-episode state: ``reset()`` at each goal, ``update(masks)`` each step, ``select(masks)`` for
    one frame with no history (the goal views)."""

    def __init__(self, spec: GeometrySpec, config: TrackingConfig | None = None) -> None:
        self.spec, self.config = spec, config or TrackingConfig()
        self._gate = math.radians(self.config.gate_deg)
        self._views: dict[str, _ViewTrack] = {}

    def reset(self) -> None:
        self._views = {}

    @property
    def following(self) -> bool:
        return bool(self._views)

    def _components(self, view: str, mask: np.ndarray | None) -> tuple[np.ndarray | None, list[Component]]:
        if mask is None:
            return None, []
        count, labels, stats, _ = cv2.connectedComponentsWithStats(np.asarray(mask, np.uint8), connectivity=8)
        bearings = column_bearings(self.spec, self.spec.camera(view), mask.shape[1])
        out = []
        for label in range(1, count):
            x, width, area = int(stats[label, cv2.CC_STAT_LEFT]), int(stats[label, cv2.CC_STAT_WIDTH]), int(stats[label, cv2.CC_STAT_AREA])
            left, right = float(bearings[x]), float(bearings[x + width - 1])  # bearings fall left to right
            out.append(Component(label, area, (left + right) / 2, (left - right) / 2))
        return labels, out

    def _fresh(self, parts: dict[str, list[Component]]) -> dict[str, list[Component]]:
        """No target followed: the largest component, those near it, and those not much smaller."""
        every = [c for cs in parts.values() for c in cs]
        if not every:
            return parts
        largest = max(every, key=lambda c: c.area)
        floor = self.config.min_component_share * largest.area
        return {v: [c for c in cs if c.area >= floor or _gap(c, largest) <= self._gate] for v, cs in parts.items()}

    def _near_target(self, parts: dict[str, list[Component]]) -> dict[str, list[Component]]:
        spans = [s for track in self._views.values() for s in track.spans]
        return {v: [c for c in cs if any(_gap(c, s) <= self._gate for s in spans)] for v, cs in parts.items()}

    def _split(self, masks: Mapping[str, np.ndarray | None]):
        labelled = {view: self._components(view, masks.get(view)) for view in self.spec.views}
        return {v: lab for v, (lab, _) in labelled.items()}, {v: cs for v, (_, cs) in labelled.items()}

    def _masks(self, labels: dict, kept: dict[str, list[Component]], every: dict[str, list[Component]],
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

    def select(self, masks: Mapping[str, np.ndarray | None]) -> dict[str, np.ndarray | None]:
        """One frame on its own (no history is read or kept): the target's components by view."""
        if not self.config.enabled:
            return {view: masks.get(view) for view in self.spec.views}
        labels, parts = self._split(masks)
        return self._masks(labels, self._fresh(parts), parts, masks)

    def update(self, masks: Mapping[str, np.ndarray | None]) -> dict[str, np.ndarray | None]:
        """This step's masks by view (None = not found) -> the target's masks, followed from the last step."""
        if not self.config.enabled:
            return {view: masks.get(view) for view in self.spec.views}
        labels, parts = self._split(masks)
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
            kept = self._fresh(parts)
            out = self._masks(labels, kept, parts, masks)
            tracks = {v: self._track(m, kept[v]) for v, m in out.items() if m is not None}
        self._views = tracks
        return out

    def _track(self, mask: np.ndarray, spans: list[Component]) -> _ViewTrack:
        columns = np.flatnonzero(mask.any(0))
        edge = self.config.edge_share * mask.shape[1]
        return _ViewTrack(mask, tuple(spans), bool(columns[0] < edge or columns[-1] + 1 > mask.shape[1] - edge))
