"""The object-geometry encoder: where the target is, from its masks, as a fixed-length vector.

The object-centric policy sees the target only through its masks, one per camera. What carries
over from one room, chair pose or chair shape to another is the target's geometry in the robot's
frame, not the room around it; this module computes that geometry with numpy, the same code in
``lm-train`` (from the simulator's masks) and on the robot (from the grounding stage's):

- per view: found, area, centroid, box, which image edges the mask touches, its second moments,
  a column profile (top and bottom row and fill of ``columns`` slices of the box, which tells a
  chair's back from its seat, so the side it is seen from), the ground range of its lowest row
  (from the camera's height and tilt), the centroid's bearing and that ground point in the body
  frame, and its angular width;
- across the views: a 360-degree histogram of the mask's pixels by body-frame bearing, and the
  target's ground point fused over the views (weighted by area).

A ``GeometrySpec`` (the camera rig and the feature sizes, with ``version``) is stored in the
checkpoint and the bundle's manifest, so the robot computes exactly the features it was trained on.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from configs.loader import build_dataclass, to_dict

#: Bumped whenever the features change meaning or order: a bundle with another version is refused.
GEOMETRY_VERSION = 1
#: The camera rigs a geometry specification may describe.
RIGS = ("mock", "spot")


@dataclass(frozen=True)
class CameraGeometry:
    """One camera on the robot body: where it looks and how wide (pinhole, square pixels)."""

    view: str
    # Heading of the optical axis in the body frame (deg, counter-clockwise, 0 = forward).
    yaw_deg: float
    # Horizontal field of view (deg).
    hfov_deg: float
    # Tilt of the optical axis below the horizon (deg).
    pitch_deg: float = 0.0
    # Height of the camera above the floor (m) and its position in the body frame (m).
    height_m: float = 0.5
    x_m: float = 0.0
    y_m: float = 0.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.hfov_deg < 180.0:
            raise ValueError(f"camera {self.view}: hfov_deg must be in [1, 180), not {self.hfov_deg}")
        if self.height_m <= 0:
            raise ValueError(f"camera {self.view}: height_m must be positive")


@dataclass(frozen=True)
class GeometrySpec:
    """The camera rig and the feature layout the geometry head was trained with."""

    cameras: tuple[CameraGeometry, ...] = ()
    # Slices of the mask's box in the column profile.
    columns: int = 8
    # Bins of the 360-degree bearing histogram.
    bearing_bins: int = 36
    # Ranges are clipped here (m) and divided by it.
    max_range_m: float = 6.0
    version: int = GEOMETRY_VERSION
    # Which robot's cameras ``cameras`` describes: the mock's four ideal ones, or Spot's body cameras
    # (sim/spot_rig.py). The manifest records it; lm-run --robot spot compares the cameras with the robot's.
    rig: str = "mock"
    _columns_cache: dict = field(default_factory=dict, compare=False, repr=False, init=False)

    def __post_init__(self) -> None:
        if self.columns < 1 or self.bearing_bins < 4 or self.max_range_m <= 0:
            raise ValueError("geometry: columns >= 1, bearing_bins >= 4 and max_range_m > 0")
        if len({c.view for c in self.cameras}) != len(self.cameras):
            raise ValueError("geometry: each view may have one camera only")
        if self.rig not in RIGS:
            raise ValueError(f"geometry: rig {self.rig!r} is not one of {', '.join(RIGS)}")

    @property
    def views(self) -> tuple[str, ...]:
        return tuple(c.view for c in self.cameras)

    @property
    def view_features(self) -> int:
        return 1 + 2 + 2 + 4 + 4 + 3 + 3 * self.columns + 2 + 2 + 2 + 1

    @property
    def size(self) -> int:
        """Length of one side's (current or goal) feature vector."""
        return len(self.cameras) * self.view_features + self.bearing_bins + 5 + 1

    def camera(self, view: str) -> CameraGeometry:
        for cam in self.cameras:
            if cam.view == view:
                return cam
        raise KeyError(view)

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping) -> "GeometrySpec":
        return build_dataclass(cls, dict(data), "geometry")


def wrap_angle(angle):
    """An angle (rad; a float or an array) wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def wrap_deg(angle):
    """An angle (deg; a float or an array) wrapped into [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


def front_camera(spec: GeometrySpec) -> CameraGeometry | None:
    """The camera looking nearest straight ahead (None for a rig without cameras)."""
    return min(spec.cameras, key=lambda c: abs(wrap_deg(c.yaw_deg)), default=None)


def _column_rays(spec: GeometrySpec, cam: CameraGeometry, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per image column: its ray's tangent (right of the axis), its body bearing (rad, falling from
    left to right, not wrapped) and the histogram bin of that bearing."""
    key = (cam.view, width)
    if key not in spec._columns_cache:
        focal = focal_px(cam, width)
        right = (np.arange(width) + 0.5 - width / 2) / focal
        bearing = math.radians(cam.yaw_deg) - np.arctan(right)
        bins = np.floor(np.mod(bearing, 2 * math.pi) / (2 * math.pi) * spec.bearing_bins).astype(np.int64)
        spec._columns_cache[key] = (right, bearing, np.minimum(bins, spec.bearing_bins - 1))
    return spec._columns_cache[key]


def column_bearings(spec: GeometrySpec, cam: CameraGeometry, width: int) -> np.ndarray:
    """Each image column's body-frame bearing (rad, counter-clockwise from forward)."""
    return _column_rays(spec, cam, width)[1]


def focal_px(cam: CameraGeometry, width: int) -> float:
    """The camera's focal length in pixels of an image ``width`` wide (pinhole, square pixels)."""
    return (width / 2) / math.tan(math.radians(cam.hfov_deg) / 2)


def horizon_row(cam: CameraGeometry, height: int, width: int) -> float:
    """The image row (from the top; it may lie outside the image) where a level camera's horizon is
    for this pitched one: rows above it see no floor. A far object standing on the floor shows
    around this row."""
    focal = focal_px(cam, width)
    return height / 2 - focal * math.tan(math.radians(cam.pitch_deg))


def ground_point(cam: CameraGeometry, right: float, down: float, max_range_m: float) -> tuple[float, float, bool]:
    """Where the ray through image tangents (``right``, ``down``) meets the floor, in the body frame.

    Returns (x, y, hit); a ray at or above the horizon (or beyond ``max_range_m``) is clipped to
    ``max_range_m`` along its bearing and ``hit`` is False.
    """
    pitch = math.radians(cam.pitch_deg)
    fall = math.sin(pitch) + math.cos(pitch) * down  # downward component of the ray (axis length 1)
    forward = math.cos(pitch) - math.sin(pitch) * down
    yaw = math.radians(cam.yaw_deg)
    hit = fall > 1e-6
    scale = cam.height_m / fall if hit else math.inf
    horizontal = math.hypot(forward, right)
    if not hit or scale * horizontal > max_range_m:
        scale, hit = max_range_m / max(horizontal, 1e-9), False
    f, r = forward * scale, right * scale
    return (cam.x_m + f * math.cos(yaw) + r * math.sin(yaw), cam.y_m + f * math.sin(yaw) - r * math.cos(yaw), hit)


def view_features(mask: np.ndarray | None, cam: CameraGeometry, spec: GeometrySpec) -> tuple[np.ndarray, np.ndarray, float]:
    """One view's features, its pixels per bearing bin, and its area in pixels."""
    out = np.zeros(spec.view_features, np.float32)
    hist = np.zeros(spec.bearing_bins, np.float64)
    if mask is None:
        return out, hist, 0.0
    mask = np.asarray(mask, bool)
    height, width = mask.shape
    col_counts = mask.sum(0)
    area = float(col_counts.sum())
    if area == 0:
        return out, hist, 0.0
    bins = _column_rays(spec, cam, width)[2]
    hist += np.bincount(bins, weights=col_counts, minlength=spec.bearing_bins)
    cols = np.flatnonzero(col_counts)
    rows_any = np.flatnonzero(mask.any(1))
    x0, x1, y0, y1 = int(cols[0]), int(cols[-1]) + 1, int(rows_any[0]), int(rows_any[-1]) + 1
    ys, xs = np.nonzero(mask)
    u, v = xs.astype(np.float64) + 0.5, ys.astype(np.float64) + 0.5
    cu, cv = u.mean(), v.mean()
    su, sv = u.std(), v.std()
    corr = float(((u - cu) * (v - cv)).mean() / (su * sv)) if su > 0 and sv > 0 else 0.0
    # Column profile: the box cut into ``columns`` slices; each slice's top and bottom row and fill.
    tops = mask.argmax(0)
    bottoms = height - 1 - mask[::-1].argmax(0)
    edges = np.linspace(x0, x1, spec.columns + 1)
    profile = np.zeros((3, spec.columns), np.float32)
    box_h = y1 - y0
    for k in range(spec.columns):
        lo, hi = int(math.floor(edges[k])), max(int(math.floor(edges[k])) + 1, int(math.ceil(edges[k + 1])))
        seen = col_counts[lo:hi] > 0
        if seen.any():
            profile[0, k] = (tops[lo:hi][seen].min() - y0) / box_h
            profile[1, k] = (bottoms[lo:hi][seen].max() + 1 - y0) / box_h
            profile[2, k] = col_counts[lo:hi].sum() / ((hi - lo) * box_h)
    focal = focal_px(cam, width)
    centre_right = (cu - width / 2) / focal
    gx, gy, hit = ground_point(cam, centre_right, (y1 - height / 2) / focal, spec.max_range_m)
    bearing = math.radians(cam.yaw_deg) - math.atan(centre_right)
    width_rad = math.atan((x1 - width / 2) / focal) - math.atan((x0 - width / 2) / focal)
    values = [
        1.0, area / (height * width), math.sqrt(area / (height * width)),
        2 * cu / width - 1, 2 * cv / height - 1,
        x0 / width, y0 / height, x1 / width, y1 / height,
        float(x0 == 0), float(x1 == width), float(y0 == 0), float(y1 == height),
        su / width, sv / height, corr,
        *profile.ravel(),
        math.hypot(gx, gy) / spec.max_range_m, float(hit),
        math.sin(bearing), math.cos(bearing),
        gx / spec.max_range_m, gy / spec.max_range_m,
        width_rad,
    ]
    out[:] = values
    return out, hist, area


def geometry_features(masks: Mapping[str, np.ndarray | None], spec: GeometrySpec) -> np.ndarray:
    """Masks by view (boolean (H, W), or None where the target was not found) -> features (spec.size,)."""
    parts, hist, fused, total = [], np.zeros(spec.bearing_bins), np.zeros(2), 0.0
    found = 0
    for cam in spec.cameras:
        feats, view_hist, area = view_features(masks.get(cam.view), cam, spec)
        parts.append(feats)
        hist += view_hist
        if area > 0:
            found += 1
            x, y = feats[-3] * spec.max_range_m, feats[-2] * spec.max_range_m
            fused += area * np.array([x, y])
            total += area
    if total > 0:
        hist /= hist.sum()
        fx, fy = fused / total
        rng, bearing = math.hypot(fx, fy), math.atan2(fy, fx)
        summary = [fx / spec.max_range_m, fy / spec.max_range_m, rng / spec.max_range_m, math.sin(bearing), math.cos(bearing)]
    else:
        summary = [0.0] * 5
    return np.concatenate([*parts, hist.astype(np.float32), np.asarray(summary, np.float32),
                           np.asarray([found / max(1, len(spec.cameras))], np.float32)])


def any_found(features: np.ndarray) -> bool:
    """Whether a feature vector saw the target in any view (its last entry: the share of views)."""
    return bool(features[-1] > 0)
