"""The last centimetres: before the robot stops, its views are compared with the goal views.

The head stops on "close enough" features. For a chair that looks alike from several sides (a
round seat), close enough is the chair centred at the right range but seen from 10-15 degrees
round its side: 20-28 cm and 10-13 degrees from the goal pose (MAP 5's misses). What tells that
orbit apart is the room around the target, which the goal views show: turned by psi, every side
and back view's content shifts sideways by about psi (moving sideways by a few centimetres shifts
it far less). So when the head decides to stop, ``FinalAlignment`` takes over:

- heading: every view's column profile of vertical edges, laid out by body bearing into one
  panorama round the robot (the target's own pixels left out), is matched against the goal views'
  (normalised correlation over turns of up to ``max_shift_deg``); where it matches by at least
  ``min_score``, the best turn is the heading error;
- centre: the target's bearing in the front view against the goal's (its mask's centroid column);
- range: the target's lowest row against the goal's (its foot on the floor: lower is nearer).

It corrects one of them at a time, centre first (turn), then heading (a sideways step, which
swings the robot round the target; the turn that re-centres it follows), then range (a step
forward or back), with a still step after each move so the next measurement sees where the robot
is. When all three agree within their tolerances the stop goes through. It gives the stop back to
the head, and says why, when the panorama does not match the goal's (the room changed) or after
``max_steps`` steps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from configs.schema import In, checked
from runtime.geometry import GeometrySpec, column_bearings, front_camera, horizon_row, wrap_angle

#: Edge profiles are taken at most this wide (px): finer is no better for a heading of degrees.
PROFILE_WIDTH = 320
#: The panorama of edges round the robot: bins (0.5 deg each) and its smoothing (bins).
PANORAMA_BINS, PANORAMA_SMOOTH_BINS = 720, 3.0
#: Class index of "none" in each head: (x, y, yaw) all "none" is the stop.
NONE, NEG, POS = 1, 0, 2
STOP = (NONE, NONE, NONE)


@dataclass(frozen=True)
@checked("alignment")
class AlignmentConfig:
    # Before a stop, turn and step until the views agree with the goal views (false: the head's
    # stop decisions alone end the episode).
    enabled: bool = True
    # The alignment takes over a stop only where the target is within this of its goal bearing (deg)
    # and its lowest row within engage_range of the goal's (share of the image height).
    engage_centre_deg: Annotated[float, In(gt=0, le=90, unit="deg")] = 10.0
    engage_range: Annotated[float, In(gt=0, le=1)] = 0.1
    # The heading agrees when the side and back views' content is within this of the goal's (deg).
    heading_tolerance_deg: Annotated[float, In(gt=0, le=30, unit="deg")] = 3.5
    # The target is centred when its bearing in the front view is within this of the goal's (deg).
    centre_tolerance_deg: Annotated[float, In(gt=0, le=30, unit="deg")] = 3.5
    # The range agrees when the target's lowest row is within this share of the image height of the goal's.
    range_tolerance: Annotated[float, In(gt=0, le=1)] = 0.03
    # The views' panorama of edges must match the goal views' by at least this correlation for a
    # heading to be measured; under it the surroundings are not the goal's, the head's stop goes through.
    min_score: Annotated[float, In(gt=0, le=1)] = 0.4
    # Largest heading error searched (deg).
    max_shift_deg: Annotated[float, In(gt=0, le=45, unit="deg")] = 30.0
    # Steps of alignment before the stop is given back to the head.
    max_steps: Annotated[int, In(ge=1, le=1000)] = 60


def edge_profile(image: np.ndarray, exclude: np.ndarray | None = None, rows: float = 1.0) -> np.ndarray:
    """A view's vertical edges, column by column: the sum of |d/dx| of its lightness down each
    column of its top ``rows`` share, at most ``PROFILE_WIDTH`` columns wide (``exclude``: pixels
    left out, the target's own)."""
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    if grey.shape[1] > PROFILE_WIDTH:
        height = max(1, round(grey.shape[0] * PROFILE_WIDTH / grey.shape[1]))
        grey = cv2.resize(grey, (PROFILE_WIDTH, height), interpolation=cv2.INTER_AREA)
        if exclude is not None:
            exclude = cv2.resize(exclude.astype(np.uint8), (PROFILE_WIDTH, height), interpolation=cv2.INTER_NEAREST) > 0
    edges = np.abs(cv2.Sobel(grey.astype(np.float32), cv2.CV_32F, 1, 0, ksize=3))
    if exclude is not None:
        edges[cv2.dilate(exclude.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0] = 0
    top = max(1, int(round(edges.shape[0] * rows)))
    return edges[:top].sum(0) / top


def horizon_share(cam, height: int, width: int) -> float:
    """The share of a view's rows above its horizon: the floor is near, and moves in the view as the
    robot moves, so the panorama reads only above it. A camera pitched down by p sees the horizon
    tan(p) * focal pixels above its centre row (``runtime.geometry.horizon_row``)."""
    return min(1.0, max(0.05, horizon_row(cam, height, width) / height))


def panorama(spec: GeometrySpec, images: Mapping[str, np.ndarray], masks: Mapping[str, np.ndarray | None]) -> np.ndarray:
    """Every view's edge profile laid out by body bearing: ``PANORAMA_BINS`` bins round the robot
    (where views overlap, their mean), smoothed, zero-mean and unit-norm over the bins seen. A turn of
    the robot by psi shifts it round by psi; moving a few centimetres barely changes it."""
    total, count = np.zeros(PANORAMA_BINS), np.zeros(PANORAMA_BINS)
    centres = (np.arange(PANORAMA_BINS) + 0.5) * (2 * math.pi / PANORAMA_BINS)
    for cam in spec.cameras:
        if cam.view not in images:
            continue
        image = np.asarray(images[cam.view])
        profile = edge_profile(image, masks.get(cam.view), horizon_share(cam, *image.shape[:2]))
        # each bin the view covers takes the profile at its bearing (interpolated between columns,
        # which are wider than a bin near the view's sides)
        axis = math.radians(cam.yaw_deg)
        relative = column_bearings(spec, cam, len(profile))[::-1] - axis  # rising, about -hfov/2..hfov/2
        offsets = wrap_angle(centres - axis)
        inside = (offsets >= relative[0]) & (offsets <= relative[-1])
        total[inside] += np.interp(offsets[inside], relative, profile[::-1])
        count[inside] += 1.0
    seen = count > 0
    out = np.zeros(PANORAMA_BINS)
    out[seen] = total[seen] / count[seen]
    out = cv2.GaussianBlur(np.concatenate([out[-8:], out, out[:8]]).reshape(1, -1).astype(np.float32),
                           (0, 0), PANORAMA_SMOOTH_BINS).ravel()[8:-8].astype(np.float64)
    out[seen] -= out[seen].mean()
    out[~seen] = 0.0
    norm = float(np.linalg.norm(out))
    return out / norm if norm > 0 else out


def panorama_turn(goal: np.ndarray, now: np.ndarray, max_deg: float) -> tuple[float, float]:
    """How far (deg, counter-clockwise positive) the robot has turned from where ``goal`` was seen,
    and the normalised correlation there (the content seen at bearing b then is at b - psi now)."""
    bins = len(goal)
    reach = max(1, int(round(max_deg / 360.0 * bins)))
    shifts = np.arange(-reach, reach + 1)
    scores = np.array([float(np.dot(goal, np.roll(now, int(k)))) for k in shifts])
    best = int(np.argmax(scores))
    fraction = 0.0
    if 0 < best < len(scores) - 1:
        left, centre, right = scores[best - 1], scores[best], scores[best + 1]
        curve = left - 2 * centre + right
        fraction = 0.5 * (left - right) / curve if curve < 0 else 0.0
    return (shifts[best] + fraction) * 360.0 / bins, float(scores[best])


@dataclass(frozen=True)
class TargetPlace:
    """The target in the front view: its centroid's bearing (deg, left positive) and its lowest row
    (share of the image height)."""

    bearing_deg: float
    foot: float

    @classmethod
    def of(cls, mask: np.ndarray | None, hfov_deg: float) -> "TargetPlace | None":
        if mask is None or not mask.any():
            return None
        height, width = mask.shape
        focal = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        rows = np.flatnonzero(mask.any(1))
        centre = float(np.nonzero(mask)[1].mean()) + 0.5
        return cls(-math.degrees(math.atan((centre - width / 2) / focal)), (rows[-1] + 1) / height)


@dataclass(frozen=True)
class Agreement:
    """One step's comparison with the goal views (None: not measured)."""

    centre_deg: float | None
    heading_deg: float | None
    range_share: float | None
    score: float

    def describe(self) -> str:
        parts = []
        if self.centre_deg is not None:
            parts.append(f"centre {self.centre_deg:+.1f} deg")
        if self.heading_deg is not None:
            parts.append(f"heading {self.heading_deg:+.1f} deg (match {self.score:.2f})")
        if self.range_share is not None:
            parts.append(f"foot {self.range_share:+.3f}")
        return ", ".join(parts) or "nothing measured"


class FinalAlignment:
    """Per episode: ``set_goal`` with the goal views, ``reset`` at each start, ``step`` every step."""

    def __init__(self, spec: GeometrySpec, config: AlignmentConfig | None = None) -> None:
        self.spec, self.config = spec, config or AlignmentConfig()
        front = front_camera(spec)
        self.front = front
        self._goal_panorama = np.zeros(PANORAMA_BINS)
        self._goal_place: TargetPlace | None = None
        self.reset()

    def reset(self) -> None:
        self.engaged = False
        self.steps = 0
        self.status = ""
        self._moved = False
        self._given_up = False

    @property
    def ready(self) -> bool:
        return self.config.enabled and self._goal_place is not None

    def set_goal(self, images: Mapping[str, np.ndarray], masks: Mapping[str, np.ndarray | None]) -> None:
        self._goal_panorama = panorama(self.spec, images, masks)
        self._goal_place = TargetPlace.of(masks.get(self.front.view), self.front.hfov_deg)
        self.reset()

    def measure(self, images: Mapping[str, np.ndarray], masks: Mapping[str, np.ndarray | None],
                only_if_near: bool = False) -> Agreement:
        """The comparison with the goal views; ``only_if_near``: the heading (the panorama, the costly
        part) is left unmeasured where the target's place says the robot is not near the goal."""
        place = TargetPlace.of(masks.get(self.front.view), self.front.hfov_deg)
        centre = foot = None
        if place is not None and self._goal_place is not None:
            centre, foot = place.bearing_deg - self._goal_place.bearing_deg, place.foot - self._goal_place.foot
        if only_if_near and not self._near(Agreement(centre, None, foot, 0.0)):
            return Agreement(centre, None, foot, 0.0)
        turn, score = panorama_turn(self._goal_panorama, panorama(self.spec, images, masks), self.config.max_shift_deg)
        return Agreement(centre, turn if score >= self.config.min_score else None, foot, score)

    def step(self, images: Mapping[str, np.ndarray], masks: Mapping[str, np.ndarray | None],
             head: tuple[int, int, int]) -> tuple[int, int, int] | None:
        """The classes to command instead of the head's, or None to keep the head's."""
        if not self.ready or self._given_up:
            return None
        if not self.engaged:
            if tuple(head) != STOP:
                return None
            agreement = self.measure(images, masks, only_if_near=True)
            if not self._near(agreement):  # a stop on the way, not at the goal: the head's to make
                return None
            self.engaged, self.steps = True, 0
        elif self._moved:  # a still step after each move: the next measurement sees where it went
            self.steps += 1
            self._moved = False
            return STOP
        else:
            agreement = self.measure(images, masks)
        self.steps += 1
        if agreement.centre_deg is None:
            return self._give_up(f"the target is not in the {self.front.view} view")
        if agreement.heading_deg is None:
            return self._give_up(f"the views match the goal views' surroundings by {agreement.score:.2f}, "
                                 f"under alignment.min_score {self.config.min_score:g}")
        config = self.config
        if abs(agreement.centre_deg) > config.centre_tolerance_deg:
            classes = (NONE, NONE, POS if agreement.centre_deg > 0 else NEG)
        elif abs(agreement.heading_deg) > config.heading_tolerance_deg:
            classes = (NONE, POS if agreement.heading_deg > 0 else NEG, NONE)
        elif abs(agreement.range_share) > config.range_tolerance:
            classes = (NEG if agreement.range_share > 0 else POS, NONE, NONE)
        else:
            self.status = f"aligned with the goal views: {agreement.describe()}"
            return STOP
        if self.steps >= config.max_steps:
            return self._give_up(f"not aligned after {self.steps} steps: {agreement.describe()}")
        self.status = f"aligning: {agreement.describe()}"
        self._moved = True
        return classes

    def _near(self, agreement: Agreement) -> bool:
        """Whether a stop is at the goal, as far as the target's place says: the alignment engages there only."""
        return (agreement.centre_deg is not None and abs(agreement.centre_deg) <= self.config.engage_centre_deg
                and abs(agreement.range_share) <= self.config.engage_range)

    def _give_up(self, why: str) -> None:
        self._given_up, self.engaged = True, False
        self.status = f"final alignment gave the stop back to the head: {why}"
        return None
