"""Objects of the target's category cut into instances, and the one the goal views mean.

The segmenter is a category segmenter: in a room with three chairs it masks three chairs. Fed
together into the geometry features, a second chair pulls the policy to itself (docs/goal-views.md
has the figures). The goal views say which chair is meant, so:

- each view's mask is cut into connected components, specks left out; in one view, components
  whose body-frame bearing spans lie mostly one inside the other are one object (a chair split by
  a leg), and in neighbouring views those whose spans come within ``merge_deg`` (one chair across
  the seam). Two chairs side by side only touch in bearing, and a string of specks between them
  joined them into one object once (docs/results/2026-12-24-one-object.md);
- each object carries its place (its bearing span) and its appearance (a histogram of its pixels'
  hues and lightness; on greyscale cameras of lightness only, since colour is not there to compare);
- ``TargetIdentity.from_goal`` picks the object the goal pose faces (in the front view, nearest
  the view's centre) and keeps its appearance; a colour word of the prompt ("grey chair") picks
  among the goal's objects on colour cameras;
- each step, ``TargetIdentity.choose`` takes the object that looks like it: while it is followed,
  among those where it was (``TargetTracker`` keeps its place); when it is not, among all, and if
  two look alike within ``appearance_margin`` it says so and chooses neither (the robot holds).

Pure numpy and OpenCV, no model: the same code on the robot and in the simulator's tools.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from runtime.geometry import wrap_angle, wrap_deg

#: Reference colours of the prompt's colour words, as hue (deg) or achromatic lightness.
HUES = {"red": 0.0, "orange": 30.0, "yellow": 55.0, "green": 120.0, "cyan": 185.0, "blue": 225.0,
        "purple": 275.0, "violet": 275.0, "pink": 320.0, "magenta": 310.0}
ACHROMATIC = {"black": (0.0, 0.3), "grey": (0.25, 0.75), "gray": (0.25, 0.75), "white": (0.75, 1.01)}
#: Hues within this many degrees of a colour word's count as that colour.
HUE_TOLERANCE_DEG = 40.0
#: Pixels of more chroma than this (a*b* units) are coloured, the others grey, black or white.
CHROMA_COLOURED = 12.0
#: Histogram bins: hues of the coloured pixels, lightness of the others; lightness on greyscale.
HUE_BINS, DARK_BINS, GREY_BINS = 12, 4, 10
#: The weight of the grey bins against the hue bins when two colour histograms are compared.
GREY_WEIGHT = 0.3
#: An object has the prompt's colour when at least this share of its pixels has it.
COLOUR_WORD_SHARE = 0.3
#: Two parts in one view are one object when the narrower's bearing span lies this much inside the other's.
SAME_VIEW_OVERLAP = 0.5


@dataclass(frozen=True)
class Part:
    """One connected component of one view's mask."""

    view: str
    label: int
    area: int
    centre: float  # bearing of the span's middle (rad, body frame)
    half: float  # half the span (rad)


def span_gap(a_centre: float, a_half: float, b_centre: float, b_half: float) -> float:
    """Angle between two bearing spans (0 where they overlap), in radians."""
    apart = abs(wrap_angle(a_centre - b_centre))
    return max(0.0, apart - a_half - b_half)


@dataclass(frozen=True)
class Appearance:
    """What an object looks like, as a soft histogram of its pixels: on colour cameras, ``HUE_BINS``
    hue bins (CIE L*a*b* angle) for the coloured pixels and ``DARK_BINS`` lightness bins for the
    grey, black and white ones; on greyscale cameras (``colour`` False) ``GREY_BINS`` lightness bins.
    A histogram, not a mean: a blue chair on a black pedestal whose mask bleeds onto an orange
    crate is still mostly blue and black, which a mean colour is not."""

    hist: np.ndarray
    lightness: np.ndarray
    colour: bool

    def distance(self, other: "Appearance") -> float:
        """1 - the histograms' intersection: 0 for the same look, 1 for nothing in common. Across
        camera kinds (a colour goal, a greyscale step) the lightness histograms are compared."""
        if self.colour and other.colour:
            return float(1.0 - np.minimum(_weighted(self.hist), _weighted(other.hist)).sum())
        return float(1.0 - np.minimum(self.lightness, other.lightness).sum())

    def share_of(self, word: str) -> float:
        """The share of the object's pixels that have the colour word's colour (colour cameras)."""
        if not self.colour:
            return 0.0
        if word in ACHROMATIC:
            low, high = ACHROMATIC[word]
            centres = (np.arange(DARK_BINS) + 0.5) / DARK_BINS
            return float(self.hist[HUE_BINS:][(centres >= low) & (centres < high)].sum())
        centres = (np.arange(HUE_BINS) + 0.5) * 360.0 / HUE_BINS
        apart = np.abs(wrap_deg(centres - _lab_hue(word)))
        return float(self.hist[:HUE_BINS][apart <= HUE_TOLERANCE_DEG].sum())


def _weighted(hist: np.ndarray) -> np.ndarray:
    """A colour histogram with its grey bins at ``GREY_WEIGHT``: a chair's colour tells it from
    another chair more than its black frame, which most chairs share."""
    out = hist * np.r_[np.ones(HUE_BINS), np.full(DARK_BINS, GREY_WEIGHT)]
    total = out.sum()
    return out / total if total > 0 else out


def _soft_bins(values: np.ndarray, bins: int, circular: bool) -> np.ndarray:
    """Counts of ``values`` (in [0, 1)) in ``bins`` bins, each value shared linearly between the two
    nearest bin centres (a small lighting shift moves mass, it does not jump)."""
    position = values * bins - 0.5
    low = np.floor(position)
    upper = position - low
    low = low.astype(np.int64)
    high = low + 1
    if circular:
        low, high = low % bins, high % bins
    else:
        low, high = np.clip(low, 0, bins - 1), np.clip(high, 0, bins - 1)
    return np.bincount(low, 1.0 - upper, bins) + np.bincount(high, upper, bins)


def _is_grey(image: np.ndarray) -> bool:
    if image.ndim == 2 or image.shape[2] == 1:
        return True
    step = max(1, image.shape[0] // 16)
    rows = image[::step]
    return bool(np.array_equal(rows[..., 0], rows[..., 1]) and np.array_equal(rows[..., 1], rows[..., 2]))


def appearance(image: np.ndarray, mask: np.ndarray) -> Appearance | None:
    """The appearance of the pixels of ``image`` under ``mask`` (same height and width), or None
    where the mask is empty. The mask is eroded by a pixel where that leaves enough, so colours
    blended with the background at the outline do not count."""
    mask = np.asarray(mask, bool)
    if image.shape[:2] != mask.shape:
        image = cv2.resize(image, (mask.shape[1], mask.shape[0]), interpolation=cv2.INTER_AREA)
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if rows.size == 0:
        return None
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    crop_mask = mask[y0:y1, x0:x1].astype(np.uint8)
    inner = cv2.erode(crop_mask, np.ones((3, 3), np.uint8))
    if inner.sum() >= max(8, crop_mask.sum() // 3):
        crop_mask = inner
    crop = np.ascontiguousarray(image[y0:y1, x0:x1])
    chosen = crop_mask.astype(bool)
    if _is_grey(image):  # the camera's kind, from the whole view: a grey chair on a colour camera is colour
        plane = crop if crop.ndim == 2 else crop[..., 0]
        hist = _soft_bins(plane[chosen].astype(np.float64) / 256.0, GREY_BINS, circular=False)
        return Appearance(hist / hist.sum(), hist / hist.sum(), False)
    pixels = cv2.cvtColor(crop, cv2.COLOR_RGB2LAB)[chosen].astype(np.float64)
    grey = cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY)[chosen].astype(np.float64)
    lightness = _soft_bins(grey / 256.0, GREY_BINS, circular=False)
    a, b = pixels[:, 1] - 128.0, pixels[:, 2] - 128.0
    coloured = np.hypot(a, b) > CHROMA_COLOURED
    hue = (np.arctan2(b[coloured], a[coloured]) / (2 * math.pi)) % 1.0
    hist = np.concatenate([_soft_bins(hue, HUE_BINS, circular=True),
                           _soft_bins(pixels[~coloured, 0] / 256.0, DARK_BINS, circular=False)])
    return Appearance(hist / hist.sum(), lightness / lightness.sum(), True)


def pixel_bins(image: np.ndarray, colour: bool) -> np.ndarray:
    """Each pixel's histogram bin, as ``appearance`` counts it (nearest bin): with ``colour``, the
    hue bin of a coloured pixel or the lightness bin (after the hue bins) of a grey one; else the
    lightness bin of ``GREY_BINS``."""
    if not colour:
        plane = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
        return np.minimum(plane.astype(np.int64) * GREY_BINS // 256, GREY_BINS - 1)
    lab = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2LAB).astype(np.float64)
    a, b = lab[..., 1] - 128.0, lab[..., 2] - 128.0
    hue = np.floor(((np.arctan2(b, a) / (2 * math.pi)) % 1.0) * HUE_BINS).astype(np.int64) % HUE_BINS
    dark = HUE_BINS + np.minimum(lab[..., 0].astype(np.int64) * DARK_BINS // 256, DARK_BINS - 1)
    return np.where(np.hypot(a, b) > CHROMA_COLOURED, hue, dark)


def like_pixels(image: np.ndarray, mask: np.ndarray, look: "Appearance", min_mass: float) -> np.ndarray:
    """The pixels under ``mask`` whose bin holds at least ``min_mass`` of ``look``'s histogram: the
    target's own colours, where its mask has run into another object's."""
    mask = np.asarray(mask, bool)
    if image.shape[:2] != mask.shape:
        image = cv2.resize(image, (mask.shape[1], mask.shape[0]), interpolation=cv2.INTER_AREA)
    colour = look.colour and not _is_grey(image)
    hist = look.hist if colour else look.lightness
    out = np.zeros_like(mask)
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if rows.size:  # the bins of the mask's bounding box only: a few thousand pixels, not the view
        box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        out[box] = mask[box] & (hist[pixel_bins(image[box], colour)] >= min_mass)
    return out


def colour_word(prompt: str | None) -> str | None:
    """The first colour word of a prompt ("grey chair" -> "grey"), or None."""
    for word in re.findall(r"[a-z]+", (prompt or "").lower()):
        if word in HUES or word in ACHROMATIC:
            return word
    return None


def matches_colour(look: Appearance, word: str) -> bool:
    """Whether at least COLOUR_WORD_SHARE of an object's pixels have the colour word's colour."""
    return look.share_of(word) >= COLOUR_WORD_SHARE


def _lab_hue(word: str) -> float:
    """The colour word's hue as L*a*b* measures it (HSV hues are not a*b* angles)."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(HUES[word] / 360.0, 0.8, 0.8)
    pixel = np.uint8([[[round(r * 255), round(g * 255), round(b * 255)]]])
    _, a, bb = cv2.cvtColor(pixel, cv2.COLOR_RGB2LAB)[0, 0].astype(float) - (0.0, 128.0, 128.0)
    return math.degrees(math.atan2(bb, a)) % 360.0


@dataclass
class Instance:
    """One object: its parts in each view, its bearing span, its area and its appearance."""

    parts: list[Part]
    centre: float
    half: float
    area: int
    look: Appearance | None = None

    @property
    def views(self) -> set[str]:
        return {p.view for p in self.parts}

    def labels(self, view: str) -> list[int]:
        return [p.label for p in self.parts if p.view == view]

    def gap(self, centre: float, half: float) -> float:
        return span_gap(self.centre, self.half, centre, half)


def _union(parts: Sequence[Part]) -> tuple[float, float]:
    """The bearing span covering every part (rad): centre and half width, unwrapped around the first."""
    base = parts[0].centre
    lows, highs = [], []
    for p in parts:
        c = base + wrap_angle(p.centre - base)
        lows.append(c - p.half)
        highs.append(c + p.half)
    low, high = min(lows), max(highs)
    return (low + high) / 2, (high - low) / 2


def one_object(a: Part, b: Part, merge_rad: float) -> bool:
    """Whether two parts are of one object. In one view, where the narrower's bearing span lies at
    least ``SAME_VIEW_OVERLAP`` inside the other's (a leg under its seat, a seat above its pedestal):
    two chairs side by side, one behind the other, only touch. In two views, where their spans come
    within ``merge_rad`` (one chair across the seam of neighbouring views)."""
    if a.view != b.view:
        return span_gap(a.centre, a.half, b.centre, b.half) <= merge_rad
    overlap = a.half + b.half - abs(wrap_angle(a.centre - b.centre))
    return overlap >= 0 and overlap >= SAME_VIEW_OVERLAP * 2 * min(a.half, b.half)


def group_parts(parts: Sequence[Part], merge_rad: float) -> list[Instance]:
    """Parts of one object (``one_object``, transitively) -> instances, largest first."""
    groups: list[list[Part]] = []
    for part in sorted(parts, key=lambda p: -p.area):
        near = [g for g in groups if any(one_object(part, q, merge_rad) for q in g)]
        if not near:
            groups.append([part])
            continue
        merged = [part] + [q for g in near for q in g]
        groups = [g for g in groups if not any(g is n for n in near)] + [merged]
    out = []
    for group in groups:
        centre, half = _union(group)
        out.append(Instance(group, centre, half, sum(p.area for p in group)))
    return sorted(out, key=lambda i: -i.area)


def measure(instance: Instance, labels: Mapping[str, np.ndarray], images: Mapping[str, np.ndarray] | None) -> None:
    """Fill in ``instance.look`` from the views' images (all its pixels, over every view it is in)."""
    if not images:
        return
    looks, weights = [], []
    for view in instance.views:
        image = images.get(view)
        if image is None:
            continue
        look = appearance(np.asarray(image), np.isin(labels[view], instance.labels(view)))
        if look is not None:
            looks.append(look)
            weights.append(sum(p.area for p in instance.parts if p.view == view))
    if not looks:
        return
    colour, total = all(look.colour for look in looks), sum(weights)
    lightness = sum(w * lk.lightness for w, lk in zip(weights, looks)) / total
    hist = sum(w * lk.hist for w, lk in zip(weights, looks)) / total if colour else lightness  # as appearance() has it
    instance.look = Appearance(hist, lightness, colour)


@dataclass(frozen=True)
class Choice:
    """What ``TargetIdentity.choose`` decided: the target's instances (none: not seen, or
    ambiguous) and, when ambiguous, why."""

    instances: tuple[Instance, ...] = ()
    ambiguous: str = ""


@dataclass
class TargetIdentity:
    """The target as the goal views show it: its appearance, and the rules to find it again."""

    look: Appearance
    accept: float
    margin: float
    gate: float
    note: str = ""
    #: The looks of the goal views' other objects: a candidate that looks more like one of them than
    #: like the target, by ``margin``, is that object (a near twin seen while the target is not).
    others: tuple[Appearance, ...] = ()

    def another(self, look: Appearance, distance: float) -> bool:
        """Whether an object at ``distance`` from the target looks more like one of the goal's other
        objects, by at least ``margin``."""
        return any(other.distance(look) + self.margin <= distance for other in self.others)

    @classmethod
    def from_goal(cls, instances: Sequence[Instance], front_axis: float, front_view: str, prompt: str | None,
                  accept: float, margin: float, gate: float) -> tuple["TargetIdentity | None", Instance | None]:
        """The instance the goal pose faces and its identity (None, None where none was measured).

        The goal pose faces its target: the instance seen in the front view nearest the view's
        axis (the largest, where no instance is in the front view). A colour word of the prompt,
        on colour cameras, picks among the instances that have that colour instead, nearest the
        axis first; where none has it the word is said and not used."""
        measured = [i for i in instances if i.look is not None]
        if not measured:
            return None, None

        def facing(pool: Sequence[Instance]) -> Instance:
            in_front = [i for i in pool if front_view in i.views]
            if in_front:
                return min(in_front, key=lambda i: span_gap(i.centre, 0.0, front_axis, 0.0))
            return max(pool, key=lambda i: i.area)

        chosen, note = facing(measured), ""
        word = colour_word(prompt)
        if word and chosen.look.colour:
            coloured = [i for i in measured if matches_colour(i.look, word)]
            if coloured:
                chosen = facing(coloured)
            else:
                note = f"no object in the goal views is {word}: the target is the one the goal pose faces"
        elif word:
            note = f"the prompt's colour '{word}' is not checked: the cameras are greyscale"
        others = tuple(i.look for i in measured if i is not chosen)
        return cls(chosen.look, accept, margin, gate, note, others), chosen

    def choose(self, candidates: Sequence[Instance], following: bool) -> Choice:
        """This step's target among ``candidates`` (each with its appearance).

        A candidate that looks more like another of the goal's objects than like the target is that
        object, never the target. ``following``: the candidates are those where the target was last
        step; every one that looks like it is kept (a chair the mask cuts in two is two instances), a
        lone candidate at up to twice the usual distance (a chair's back is lit otherwise than its
        seat). Not following: the one that looks most like it and those beside it (within the
        tracker's gate); refused when another, elsewhere, looks as much like it (within ``margin``)."""
        scored = sorted(((self.look.distance(c.look), c) for c in candidates if c.look is not None), key=lambda t: t[0])
        scored = [(d, c) for d, c in scored if not self.another(c.look, d)]
        if following:
            limit = self.accept * (2.0 if len(scored) == 1 else 1.0)
            return Choice(tuple(c for d, c in scored if d <= limit))
        alike = [(d, c) for d, c in scored if d <= self.accept]
        if not alike:
            return Choice()
        best_d, best = alike[0]
        beside = tuple(c for d, c in alike if c.gap(best.centre, best.half) <= self.gate)
        rivals = [(d, c) for d, c in alike if c.gap(best.centre, best.half) > self.gate and d - best_d < self.margin]
        if rivals:
            apart = math.degrees(abs(wrap_angle(rivals[0][1].centre - best.centre)))
            return Choice((), f"{len(rivals) + 1} objects {apart:.0f} deg apart look like the target (appearance "
                              f"distances {best_d:.2f} and {rivals[0][0]:.2f}, within {self.margin:g})")
        return Choice(beside)
