"""Scoring of evaluation episodes: the thesis' pose and centre-of-mass criteria, and the
standard navigation metrics (SR, OSR, SPL, NE, TL, nDTW, SDTW) of shared/seeds/001 B.1.

Poses are planar (x m, y m, yaw rad) in the world; paths are sequences of (x, y).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from runtime.geometry import wrap_deg

#: The thesis' success thresholds: translation (m) and rotation (deg).
STRICT = (0.20, 5.0)
RELAXED = (0.30, 10.0)
#: The thesis' centre-of-mass criterion: 90 px in a 640 px wide front view.
COM_THRESHOLD_PX = 90.0
COM_REFERENCE_WIDTH_PX = 640


@dataclass(frozen=True)
class PoseError:
    translation_m: float
    rotation_deg: float

    def within(self, thresholds: tuple[float, float]) -> bool:
        return self.translation_m <= thresholds[0] and abs(self.rotation_deg) <= thresholds[1]


def pose_error(final: Sequence[float], goal: Sequence[float]) -> PoseError:
    """Translation and signed rotation error of the final pose against the goal pose."""
    return PoseError(
        translation_m=math.hypot(final[0] - goal[0], final[1] - goal[1]),
        rotation_deg=wrap_deg(math.degrees(final[2] - goal[2])),
    )


def com_success(achieved_px: tuple[float, float] | None, goal_px: tuple[float, float] | None,
                image_width_px: int, threshold_px: float = COM_THRESHOLD_PX) -> tuple[bool, float | None]:
    """Target-mask centre of mass within ``threshold_px`` (stated for a 640 px wide view) of the goal's.

    Distances are scaled to the 640 px width the thesis used; a target not visible fails.
    """
    if achieved_px is None or goal_px is None:
        return False, None
    scale = COM_REFERENCE_WIDTH_PX / image_width_px
    distance = math.hypot(achieved_px[0] - goal_px[0], achieved_px[1] - goal_px[1]) * scale
    return distance <= threshold_px, distance


def mask_centre_of_mass(mask: np.ndarray) -> tuple[float, float] | None:
    """(x, y) pixel centre of mass of a boolean mask; None when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return float(xs.mean()), float(ys.mean())


def path_length(path: Sequence[Sequence[float]]) -> float:
    points = np.asarray(path, dtype=float)[:, :2]
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def dtw(reference: Sequence[Sequence[float]], query: Sequence[Sequence[float]]) -> float:
    """Dynamic time warping distance with Euclidean point costs."""
    ref = np.asarray(reference, dtype=float)[:, :2]
    qry = np.asarray(query, dtype=float)[:, :2]
    n, m = len(ref), len(qry)
    cost = np.full((n + 1, m + 1), np.inf)
    cost[0, 0] = 0.0
    for i in range(1, n + 1):
        distances = np.linalg.norm(qry - ref[i - 1], axis=1)
        for j in range(1, m + 1):
            cost[i, j] = distances[j - 1] + min(cost[i - 1, j], cost[i, j - 1], cost[i - 1, j - 1])
    return float(cost[n, m])


def ndtw(reference: Sequence[Sequence[float]], query: Sequence[Sequence[float]], threshold_m: float) -> float:
    """Normalised DTW: exp(-DTW(R, Q) / (|R| * d_th)), 1 for a path that follows R exactly."""
    return math.exp(-dtw(reference, query) / (len(reference) * threshold_m))


@dataclass(frozen=True)
class EpisodeScore:
    translation_m: float
    rotation_deg: float
    strict: bool
    relaxed: bool
    com: bool | None
    com_distance_px: float | None
    success: bool            # SR's success: final position within the distance threshold
    oracle_success: bool     # OSR: some point of the path within it
    spl: float
    navigation_error_m: float
    trajectory_length_m: float
    ndtw: float | None
    sdtw: float | None


def score_episode(path: Sequence[Sequence[float]], goal: Sequence[float], threshold_m: float = RELAXED[0],
                  reference: Sequence[Sequence[float]] | None = None,
                  com: tuple[bool, float | None] | None = None) -> EpisodeScore:
    """Score one episode from its path of poses (x, y, yaw), the first being the start."""
    points = np.asarray(path, dtype=float)
    final = points[-1]
    error = pose_error(final, goal)
    distances = np.hypot(points[:, 0] - goal[0], points[:, 1] - goal[1])
    success = bool(distances[-1] <= threshold_m)
    travelled = path_length(points)
    shortest = float(distances[0])
    spl = float(success) * (shortest / max(travelled, shortest) if max(travelled, shortest) > 0 else 1.0)
    n = ndtw(reference, points, threshold_m) if reference is not None and len(reference) else None
    return EpisodeScore(
        translation_m=error.translation_m, rotation_deg=error.rotation_deg,
        strict=error.within(STRICT), relaxed=error.within(RELAXED),
        com=None if com is None else com[0], com_distance_px=None if com is None else com[1],
        success=success, oracle_success=bool((distances <= threshold_m).any()), spl=spl,
        navigation_error_m=float(distances[-1]), trajectory_length_m=travelled,
        ndtw=n, sdtw=None if n is None else float(success) * n,
    )


def summarise(scores: Sequence[EpisodeScore]) -> dict[str, float]:
    """Rates in percent and means over episodes, as the thesis' tables report them."""
    if not scores:
        return {}

    def rate(values):
        values = [v for v in values if v is not None]
        return 100.0 * sum(values) / len(values) if values else float("nan")

    def mean(values):
        values = [v for v in values if v is not None]
        return float(np.mean(values)) if values else float("nan")

    return {
        "episodes": len(scores),
        "strict_pct": rate(s.strict for s in scores),
        "relaxed_pct": rate(s.relaxed for s in scores),
        "com_pct": rate(s.com for s in scores),
        "SR": rate(s.success for s in scores),
        "OSR": rate(s.oracle_success for s in scores),
        "SPL": 100.0 * mean(s.spl for s in scores),
        "NE_m": mean(s.navigation_error_m for s in scores),
        "TL_m": mean(s.trajectory_length_m for s in scores),
        "nDTW": 100.0 * mean(s.ndtw for s in scores),
        "SDTW": 100.0 * mean(s.sdtw for s in scores),
    }


def mask_iou(predicted, truth) -> dict:
    """Masks (N, H, W), or N masks each of its own size, against the simulator's: mean IoU over the
    views where either is non-empty, the IoU of all pixels pooled, and how often a view's found /
    not-found disagrees."""
    pairs = [(np.asarray(p, bool), np.asarray(t, bool)) for p, t in zip(predicted, truth)]
    inter = np.array([(p & t).sum() for p, t in pairs], np.int64)
    union = np.array([(p | t).sum() for p, t in pairs], np.int64)
    seen = union > 0
    found_p, found_t = np.array([p.any() for p, _ in pairs], bool), np.array([t.any() for _, t in pairs], bool)
    return {"mean_iou": float((inter[seen] / union[seen]).mean()) if seen.any() else 1.0,
            "pooled_iou": float(inter.sum() / max(1, union.sum())),
            "views": int(len(truth)), "views_with_target": int(found_t.sum()),
            "missed_views": int((found_t & ~found_p).sum()), "false_views": int((found_p & ~found_t).sum())}
