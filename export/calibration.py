"""Real frames for int8 calibration and its checks: recorded MCAP episodes or a folder of images.

Calibration ranges and the checks that follow are only as good as the frames: random pixels
neither look like a room nor like each other, so ``lm-export --precision int8`` takes recorded
episodes (``lm-run --record``, ``lm-collect``) or images from the robot's cameras. Every sample
comes with a goal (the episode's own goal views), so the checks compare actions, not only
features.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from configs.errors import UserError
from runtime.preprocess import stack_views

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
GOLDEN = (5 ** 0.5 - 1) / 2


@dataclass(frozen=True)
class Frames:
    """Prepared uint8 current views (N, V, H, W, 3), each with its goal views (N, V, H, W, 3)."""

    views: np.ndarray
    goals: np.ndarray
    source: str

    def __len__(self) -> int:
        return len(self.views)

    def split(self, holdout: float) -> tuple["Frames", "Frames"]:
        """(calibration, hold-out): every k-th sample is held out, so both span all episodes."""
        count = len(self)
        held = max(1, round(count * holdout))
        if count - held < 1:
            raise UserError(f"{self.source} gave {count} sample(s): int8 needs at least 2 (calibration and hold-out), "
                            "record more frames")
        mask = np.zeros(count, bool)
        mask[np.linspace(0, count - 1, held).round().astype(int)] = True
        return (Frames(self.views[~mask], self.goals[~mask], self.source),
                Frames(self.views[mask], self.goals[mask], self.source))

    def images(self) -> np.ndarray:
        """Every view image of the samples and their goals, (M, H, W, 3), for calibrating an encoder."""
        goals = np.unique(self.goals.reshape(len(self), -1), axis=0).reshape(-1, *self.goals.shape[1:])
        return np.concatenate([self.views, goals]).reshape(-1, *self.views.shape[2:])


Sample = tuple[dict[str, np.ndarray], dict[str, np.ndarray]]
"""One sample as recorded: the camera images by view, and the goal images by view."""


def _evenly(count: int, limit: int) -> list[int]:
    if count <= limit:
        return list(range(count))
    return sorted({int(i) for i in np.linspace(0, count - 1, limit).round()})


def _from_episodes(files: list[Path], order: tuple[str, ...], limit: int) -> tuple[list[Sample], str]:
    from runtime.recording import read_episode

    # Steps from up to ``limit`` episodes spread over the list (they come sorted by start), each
    # episode's taken at another phase along it (golden-ratio steps), so the samples span starts,
    # distances and headings, and both the approach and the final stop.
    picked = [files[i] for i in _evenly(len(files), limit)]
    per_file = max(1, -(-limit // len(picked)))
    samples: list[Sample] = []
    for number, file in enumerate(picked):
        try:
            episode = read_episode(file)
        except Exception as exc:  # mcap raises several types for damaged files
            raise UserError(f"cannot read {file} ({type(exc).__name__}: {exc}): pass recorded episodes") from None
        if set(order) - set(episode.goal):
            raise UserError(f"{file} has no goal views for {', '.join(sorted(set(order) - set(episode.goal)))}: "
                            "calibrate on episodes recorded with this bundle's views")
        steps = [k for k, frames in enumerate(episode.steps) if not set(order) - set(frames)]
        phase = (number * GOLDEN) % 1.0
        for offset in range(min(per_file, len(steps))):
            k = steps[int(((phase + offset / per_file) % 1.0) * len(steps))]
            samples.append((episode.steps[k], episode.goal))
    if not samples:
        raise UserError(f"the episodes in {files[0].parent} hold no steps with all of {', '.join(order)}: "
                        "record episodes with lm-run --record or lm-collect")
    return samples[:limit], f"{len(picked)} episode(s) in {files[0].parent}"


def _from_images(files: list[Path], order: tuple[str, ...], limit: int) -> tuple[list[Sample], str]:
    import cv2

    views = len(order)
    if len(files) < 2 * views:
        raise UserError(f"{files[0].parent} holds {len(files)} image(s): a sample takes {views} (one per view) and "
                        f"int8 needs 2 samples at least, so pass {2 * views} images or more")
    images = []
    for file in files[: limit * views]:
        image = cv2.imread(str(file), cv2.IMREAD_COLOR)
        if image is None:
            raise UserError(f"cannot decode {file}: pass PNG or JPEG images")
        images.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    current = [dict(zip(order, images[i:i + views])) for i in range(0, len(images) - views + 1, views)]
    # A folder of images has no goals: each sample's goal is the next sample's views.
    return list(zip(current, current[1:] + current[:1])), f"{len(images)} image(s) in {files[0].parent}"


def load_samples(path: str | Path, order: tuple[str, ...], limit: int) -> tuple[list[Sample], str]:
    """Up to ``limit`` samples as recorded, from an MCAP episode, a directory of them, or of images.

    Images in a directory are taken in name order, ``len(order)`` at a time as the views of one
    sample; each sample's goal is the next sample's views. Returns the samples and where they came from.
    """
    path = Path(path)
    if not path.exists():
        raise UserError(f"calibration data {path} does not exist: pass recorded episodes (.mcap) or a folder of images")
    if path.is_file():
        if path.suffix != ".mcap":
            raise UserError(f"calibration data {path} is not an .mcap episode: pass episodes or a folder of images")
        return _from_episodes([path], order, limit)
    episodes = sorted(path.glob("*.mcap"))
    if episodes:
        return _from_episodes(episodes, order, limit)
    images = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if images:
        return _from_images(images, order, limit)
    raise UserError(f"{path} holds neither .mcap episodes nor images ({', '.join(IMAGE_SUFFIXES)}): "
                    "record episodes with lm-run --record or lm-collect")


def prepare(samples: list[Sample], order: tuple[str, ...], size: tuple[int, int], source: str) -> Frames:
    """Samples as the bundle's encoder takes them: views in ``order``, resized like the runtime does."""
    goals: dict[int, np.ndarray] = {}  # an episode's goal is stacked once for all its samples
    views = [stack_views(current, order, size) for current, _ in samples]
    stacked = [goals.setdefault(id(goal), stack_views(goal, order, size)) for _, goal in samples]
    return Frames(np.stack(views), np.stack(stacked), source)


def load_frames(path: str | Path, order: tuple[str, ...], size: tuple[int, int], limit: int) -> Frames:
    """Up to ``limit`` prepared samples from recorded episodes or images (see ``load_samples``)."""
    samples, source = load_samples(path, order, limit)
    return prepare(samples, order, size, source)
