"""``lm-train --recipe segmenter``: the category segmenter (``policy.segmenter``) from renders.

1. Render: in ``worlds`` randomised worlds (``sim.procedural``; ``map1_share`` of them MAP 1, the
   training room; with ``pedestal_share`` > 0 that share of the others a pedestal chair) the
   robot stands at ``poses_per_world`` poses: the goal itself, then in turn a start around the
   goal (up to ``pose_radius_m`` from it, on the side away from the chair) and a pose anywhere
   around the chair (``near_chair_m`` from its centre, so close-ups where the chair fills a view
   and leaves it across an edge are seen too), any heading; each pose gives the four views' RGB
   images and the simulator's segmentation of every chair as labels (the target and
   the world's other chairs: a category segmenter).
2. Train: random crops (after shrinking half the batches, down to ``zoom_out``), flips and colour
   jitter; binary cross-entropy plus soft Dice on the target's channel.
3. Select: after each epoch, the mask IoU on renders of ``holdout_worlds`` held-out randomised
   worlds (seeds no training world uses); the best epoch is written.

``lm-train --recipe segmenter --init SEG.pt DATA...`` fine-tunes an existing segmenter on recorded
episodes with target masks instead (a robot's own recordings, ``lm-collect --target-masks`` or
``lm-run --record`` with masks), holding out ``holdout_share`` of the episodes for the selection.

MAPs 2-5 are never touched: not for rendering, statistics or selection.
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.metrics import mask_iou
from training.settings import SegmenterRecipeConfig

#: Held-out worlds' seeds start here (the object-centric recipe's selection uses 1,000,000 on).
HOLDOUT_SEED_BASE = 2_000_000


@dataclass
class Renders:
    """Views (N, H, W, 3) uint8 and the target's masks (N, H, W) bool, one row per camera view."""

    images: np.ndarray
    masks: np.ndarray

    @classmethod
    def join(cls, parts: list[Renders]) -> Renders:
        return cls(np.concatenate([p.images for p in parts]), np.concatenate([p.masks for p in parts]))

    def __len__(self) -> int:
        return len(self.masks)


# -- rendering, one process per worker ---------------------------------------------------------
_RENDER: dict = {}


def _spot_rig(camera_size: tuple[int, int]):
    """Spot's rig at ``camera_size``, greyscale, one per worker process."""
    key = ("spot-rig", tuple(camera_size))
    if key not in _RENDER:
        from sim.spot_rig import SpotRig

        _RENDER[key] = SpotRig(image_size=tuple(camera_size))
    return _RENDER[key]


def _world_renderer(kind: str, seed: int, size: tuple[int, int], rig=None):
    """(renderer, goal pose, target pose) of one world, ready to render (with ``rig``: its cameras)."""
    from sim.spot_rig import spot_procedural_renderer, spot_world_renderer

    if kind == "map1":
        key = ("map1", rig is not None)
        if key not in _RENDER:
            from sim.scene import SceneRenderer
            from sim.world import load_world

            world = load_world("map1")
            placed = {world.target_body: world.target_pose} if world.target_pose else None
            renderer = (spot_world_renderer(rig, "map1") if rig is not None
                        else SceneRenderer(world.scene, size, body_poses=placed, target_body=world.target_body))
            target = renderer.body_pose(world.target_body)
            _RENDER[key] = (renderer, world.goal_pose(target), target)
        return _RENDER[key]
    from sim.procedural import RandomWorld, procedural_renderer

    world = RandomWorld.sample(seed)
    renderer = spot_procedural_renderer(rig) if rig is not None else procedural_renderer(size)
    world.apply(renderer)
    return renderer, world.goal_pose, world.target_pose


#: Distances (m) from the chair's centre of the poses drawn around it.
NEAR_CHAIR_M = (0.7, 2.8)


def sample_poses(goal: tuple[float, float, float], target: tuple[float, float, float], count: int, radius_m: float,
                 rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """The goal pose, then ``count - 1`` poses: starts up to ``radius_m`` from the goal (away from
    the chair) and poses anywhere around the chair, in turn, any heading."""
    from sim.procedural import random_start

    poses = [goal]
    while len(poses) < count:
        if len(poses) % 2:
            poses.append(random_start(goal, rng, radius_m).pose)
        else:
            distance, bearing = rng.uniform(*NEAR_CHAIR_M), rng.uniform(-math.pi, math.pi)
            poses.append((target[0] + distance * math.cos(bearing), target[1] + distance * math.sin(bearing),
                          float(rng.uniform(-math.pi, math.pi))))
    return poses


def render_world(task: tuple) -> Renders:
    """(kind, seed, poses, image size, radius[, Spot camera size]) -> every view of every pose,
    with its target mask. With a Spot camera size the views are Spot's (greyscale, through the
    driver's stitching), resized to the segmenter's input as the runtime resizes them."""
    from runtime.preprocess import prepare_view
    from sim.rig import MOCK_CAMERAS

    kind, seed, count, size, radius, *spot = task
    rig = _spot_rig(spot[0]) if spot and spot[0] else None
    renderer, goal, target = _world_renderer(kind, seed, tuple(size), rig)
    rng = np.random.default_rng([seed, 23])
    images, masks = [], []
    for pose in sample_poses(goal, target, count, radius, rng):
        if rig is not None:
            views, view_masks = rig.views(renderer, *pose), rig.target_masks(renderer, *pose, category=True)
            images += [prepare_view(views[view], size) for view in ("front", "left", "right", "back")]
            masks += [as_input_mask(view_masks[view], size) for view in ("front", "left", "right", "back")]
            continue
        rgb, target_masks = renderer.render_with_masks(*pose, category=True)
        images += [rgb[cam.view] for cam in MOCK_CAMERAS]
        masks += [target_masks[cam.view] for cam in MOCK_CAMERAS]
    return Renders(np.stack(images), np.stack(masks))


def as_input_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    return cv2.resize(mask.astype(np.uint8), (size[1], size[0]), interpolation=cv2.INTER_NEAREST) > 0


def render_worlds(tasks: list[tuple], workers: int) -> Renders:
    if workers > 1 and len(tasks) > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            return Renders.join(pool.map(render_world, tasks, chunksize=2))
    return Renders.join([render_world(t) for t in tasks])


def world_tasks(recipe: SegmenterRecipeConfig, holdout: bool = False) -> list[tuple]:
    """The (kind, seed, poses, size, radius) of each training (or held-out) world."""
    rng = np.random.default_rng([recipe.seed, 5])
    size = tuple(recipe.image_size)
    spot = tuple(recipe.spot_image_size) if recipe.rig == "spot" else None
    if holdout:
        return [("random", HOLDOUT_SEED_BASE + recipe.seed * 1000 + i, recipe.poses_per_world, size, recipe.pose_radius_m,
                 spot) for i in range(recipe.holdout_worlds)]
    tasks, seed = [], recipe.seed * 100_000 + 50_000
    for _ in range(recipe.worlds):
        kind = "map1" if rng.random() < recipe.map1_share else "random"
        if kind == "random" and recipe.pedestal_share > 0:
            seed = next_world_with_a_pedestal(seed, rng.random() < recipe.pedestal_share)
        tasks.append((kind, seed, recipe.poses_per_world, size, recipe.pose_radius_m, spot))
        seed += 1
    return tasks


def next_world_with_a_pedestal(seed: int, pedestal: bool) -> int:
    """The first randomised world from ``seed`` on whose target chair stands on a pedestal (or on
    legs): the share of pedestal chairs is chosen by skipping seeds, so the generator, and with it
    every held-out world, stays as it is."""
    from sim.procedural import RandomWorld

    while RandomWorld.sample(seed).on_pedestal is not pedestal:
        seed += 1
    return seed


# -- scoring -----------------------------------------------------------------------------------
def predict(model, images: np.ndarray, batch: int = 32) -> np.ndarray:
    """Target-channel masks (N, H, W) of the torch segmenter (logit > 0) on uint8 views (N, H, W, 3)."""
    import torch

    out = []
    model.eval()
    with torch.no_grad():
        for start in range(0, len(images), batch):
            logits = model(torch.from_numpy(np.ascontiguousarray(images[start:start + batch])))
            out.append((logits[:, 0] > 0).numpy())
    return np.concatenate(out) if out else np.zeros(images.shape[:3], bool)


# -- training ----------------------------------------------------------------------------------
def _zoomed_out(images: np.ndarray, masks: np.ndarray, zoom_out: float, rng: np.random.Generator):
    """Half the batches shrunk by a factor drawn from [``zoom_out``, 1], as if every chair stood
    farther away than the renders put it: the views of a chair across a room are few pixels, and
    poses that far are a small share of the renders. A mask pixel is kept where the target
    covered at least half of it."""
    import cv2

    if zoom_out >= 1 or rng.random() < 0.5:
        return images, masks
    n, height, width = masks.shape
    scale = float(rng.uniform(zoom_out, 1.0))
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    shrunk = np.stack([cv2.resize(image, size, interpolation=cv2.INTER_AREA) for image in images])
    covered = np.stack([cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) for mask in masks])
    return shrunk, covered >= 0.5


def _augment(images, masks, crop: int, rng: np.random.Generator, zoom_out: float = 1.0):
    """A random crop (the network is fully convolutional, so crops keep the objects' scale;
    ``zoom_out`` < 1 shrinks half the batches first, ``_zoomed_out``), a horizontal flip,
    brightness, contrast and per-channel gain, and pixel noise."""
    import torch

    images, masks = _zoomed_out(images, masks, zoom_out, rng)
    n, height, width = masks.shape
    size_h, size_w = min(crop, height), min(crop, width)
    y, x = int(rng.integers(0, height - size_h + 1)), int(rng.integers(0, width - size_w + 1))
    views = torch.from_numpy(np.ascontiguousarray(images[:, y:y + size_h, x:x + size_w])).float()
    target = torch.from_numpy(np.ascontiguousarray(masks[:, y:y + size_h, x:x + size_w])).float()
    if rng.random() < 0.5:
        views, target = views.flip(2), target.flip(2)
    gain = torch.from_numpy(rng.uniform(0.8, 1.2, (n, 1, 1, 3))).float()
    contrast = torch.from_numpy(rng.uniform(0.75, 1.25, (n, 1, 1, 1))).float()
    bias = torch.from_numpy(rng.uniform(-25, 25, (n, 1, 1, 1))).float()
    mean = views.mean(dim=(1, 2, 3), keepdim=True)
    views = (views - mean) * contrast + mean * gain + bias
    views = views + torch.randn_like(views) * float(rng.uniform(0, 6))
    return views.clamp(0, 255), target


def _loss(logits, target):
    import torch.nn.functional as F

    logits = logits[:, 0]  # the target's pixels count twice: thin legs are few pixels but set the mask's lowest row
    bce = F.binary_cross_entropy_with_logits(logits, target, pos_weight=logits.new_tensor(2.0))
    probs = logits.sigmoid()  # Dice over the whole batch: a view without the target is not a 0/1 lottery
    dice = 1 - (2 * (probs * target).sum() + 1) / (probs.sum() + target.sum() + 1)
    return bce + dice


def _scored(model, held_out: Renders, epoch: int, loss: float | None, began: float) -> dict:
    score = mask_iou(predict(model, held_out.images), held_out.masks)
    return {"epoch": epoch, "loss": loss, **{f"held_out_{k}": v for k, v in score.items()},
            "elapsed_s": time.monotonic() - began}


def fit_segmenter(model, train: Renders, held_out: Renders, recipe: SegmenterRecipeConfig,
                  say: Callable[[str], None], start_scored: bool = False) -> list[dict]:
    """Train ``model`` in place; it ends with the weights of the best held-out epoch. Returns the history.

    ``start_scored`` (fine-tuning a segmenter): the model as given is epoch 0 of the history and
    one of the candidates, so a fine-tuning that only makes it worse on held-out data writes it
    back unchanged rather than the least bad epoch."""
    import torch

    torch.manual_seed(recipe.seed)
    rng = np.random.default_rng([recipe.seed, 11])
    optimiser = torch.optim.AdamW(model.parameters(), lr=recipe.lr, weight_decay=1e-4)
    steps = recipe.epochs * math.ceil(len(train) / recipe.batch_size)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=recipe.lr, total_steps=max(1, steps), pct_start=0.15)
    history, kept = [], None
    began = time.monotonic()
    if start_scored:
        entry = _scored(model, held_out, 0, None, began)
        history.append(entry)
        say(f"as it starts: held-out IoU {entry['held_out_mean_iou']:.3f} (pooled {entry['held_out_pooled_iou']:.3f})")
        kept = {k: v.clone() for k, v in model.state_dict().items()}
    for epoch in range(1, recipe.epochs + 1):
        model.train()
        order = rng.permutation(len(train))
        total = 0.0
        for start in range(0, len(order), recipe.batch_size):
            index = np.sort(order[start:start + recipe.batch_size])
            views, target = _augment(train.images[index], train.masks[index], recipe.crop, rng, recipe.zoom_out)
            loss = _loss(model(views), target)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(index)
        entry = _scored(model, held_out, epoch, total / len(train), began)
        history.append(entry)
        say(f"epoch {epoch}: loss {entry['loss']:.3f}, held-out IoU {entry['held_out_mean_iou']:.3f} (pooled "
            f"{entry['held_out_pooled_iou']:.3f}), missed {entry['held_out_missed_views']} and false "
            f"{entry['held_out_false_views']} of {entry['held_out_views']} views, {entry['elapsed_s']:.0f} s")
        if selected_entry(history) is entry:
            kept = {k: v.clone() for k, v in model.state_dict().items()}
    model.load_state_dict(kept)
    model.eval()
    return history


def selected_entry(history: list[dict]) -> dict:
    """The history's selected epoch, as ``fit_segmenter`` keeps it: the best held-out mean IoU, the
    start (epoch 0) among equals, else the later of them."""
    return max(history, key=lambda h: (h["held_out_mean_iou"], h["epoch"] == 0, h["epoch"]))


def segmenter_recipe(out: Path, recipe: SegmenterRecipeConfig, say: Callable[[str], None],
                     init: Path | None = None, recordings: list[Path] | None = None,
                     labels: Path | None = None) -> dict:
    """Render (or read ``recordings``, or distil from a teacher's ``labels``), train, select and
    write the segmenter; returns its history."""
    from policy.segmenter import (
        Segmenter,
        SegmenterConfig,
        load_segmenter,
        save_segmenter,
    )

    import torch

    began = time.monotonic()
    torch.manual_seed(recipe.seed)  # the initial weights too, so that a run repeats
    model = load_segmenter(init) if init else Segmenter(SegmenterConfig(widths=tuple(recipe.widths),
                                                                        input_size=tuple(recipe.image_size)))
    teacher = None
    if labels:
        train, held_out, teacher = teacher_renders(labels, recipe, tuple(model.config.input_size))
        say(f"{teacher['name']}'s labels: {teacher['train_views']} views of {teacher['train_recordings']} recordings "
            f"to train on (with {len(train) - teacher['train_views']} rendered), {len(held_out)} views of "
            f"{teacher['held_out_recordings']} held-out recordings to select on")
    elif recordings:
        train, held_out = recorded_renders(recordings, tuple(model.config.input_size), recipe.holdout_share, recipe.seed)
        say(f"recorded frames: {len(train)} views to train on, {len(held_out)} held out")
    else:
        held_out = render_worlds(world_tasks(recipe, holdout=True), recipe.workers)
        train = render_worlds(world_tasks(recipe), recipe.workers)
        say(f"rendered {len(train)} training views ({train.masks.any((1, 2)).mean():.0%} show a chair) and "
            f"{len(held_out)} held-out views in {time.monotonic() - began:.0f} s")
    constant = constant_mask_iou(train.masks, held_out.masks)
    history = fit_segmenter(model, train, held_out, recipe, say, start_scored=init is not None)
    best = selected_entry(history)
    result = {"recipe": "segmenter", "selected_epoch": best["epoch"], "history": history,
              "constant_mask_iou": constant, "train_views": len(train), "held_out_views": len(held_out),
              "wall_time_s": time.monotonic() - began, "config": model.config.to_dict(),
              "init": str(init) if init else None, "recordings": [str(p) for p in recordings or []],
              "settings": _asdict(recipe)}
    extra = {k: result[k] for k in ("selected_epoch", "constant_mask_iou", "wall_time_s")} | {
        "held_out_mean_iou": best["held_out_mean_iou"], "views": _views_seen(recipe, model, recordings, teacher)}
    if teacher:
        # What lm-export's gate reads: the student's IoU against its teacher on recordings it never saw.
        teacher["held_out_teacher_iou"] = best["held_out_mean_iou"]
        result["teacher"] = extra["teacher"] = teacher
    save_segmenter(model, out, extra)
    return result


def teacher_renders(labels: Path, recipe: SegmenterRecipeConfig, size: tuple[int, int]) -> tuple[Renders, Renders, dict]:
    """A teacher's kept labels (``lm-label``), split by recording, the training side mixed with
    ``label_render_worlds`` worlds' renders; and what the checkpoint records of the teacher."""
    from training.labels import labelled_views, split_by_recording

    images, masks, keys, index = labelled_views(labels, size)
    held = split_by_recording(keys, recipe.label_holdout_share, recipe.seed)
    train = Renders(images[~held], masks[~held])
    held_keys = sorted({k for k, h in zip(keys, held) if h})
    teacher = {**index["teacher"], "labels": str(Path(labels).resolve()), "label_counts": index["counts"],
               "train_views": len(train), "train_recordings": len(set(keys)) - len(held_keys),
               "held_out_recordings": len(held_keys), "held_out_keys": held_keys}
    if recipe.label_render_worlds:
        from dataclasses import replace

        mixed = replace(recipe, worlds=recipe.label_render_worlds, image_size=size)
        train = Renders.join([train, render_worlds(world_tasks(mixed), recipe.workers)])
    return train, Renders(images[held], masks[held]), teacher


def _views_seen(recipe: SegmenterRecipeConfig, model, recordings, teacher: dict | None = None) -> str:
    """What the segmenter learnt from, for its manifest: a rig's renders, or recordings (after
    what the checkpoint it started from had learnt), or a teacher's labels."""
    if teacher:
        before = getattr(model, "training_info", {}).get("views")
        return f"labels of {teacher['name']}" + (f" (fine-tuned from {before})" if before else "")
    if recordings:
        before = getattr(model, "training_info", {}).get("views", "unknown")
        return f"recordings (fine-tuned from {before})"
    if recipe.rig == "spot":
        return "spot rig renders, cameras " + "x".join(map(str, recipe.spot_image_size))
    return "mock rig renders"


def constant_mask_iou(train_masks: np.ndarray, held_out_masks: np.ndarray) -> float:
    """The held-out IoU of the best constant answer: every view given the pixels that are the target
    in at least half of the training views' masks, or, where none is, the pixels most often it
    (a floor a trained segmenter has to beat)."""
    frequency = train_masks.mean(0)
    constant = frequency >= min(0.5, float(frequency.max()))
    return mask_iou(np.broadcast_to(constant, held_out_masks.shape), held_out_masks)["mean_iou"]


def recorded_renders(paths: list[Path], size: tuple[int, int], holdout_share: float, seed: int) -> tuple[Renders, Renders]:
    """Recorded episodes with target masks -> (training, held-out) views, split by episode."""
    from policy.train import load_episodes
    from sim.rig import MOCK_CAMERAS
    from training.labels import split_by_recording

    views = tuple(c.view for c in MOCK_CAMERAS)
    data = load_episodes(paths, views, size, 1, target_masks=True)
    keep = split_by_recording([str(e) for e in data.episode], holdout_share, seed, stream=3, too_few=(
        "fine-tuning the segmenter needs at least two recorded episodes (one is held out to select on)"))
    images, masks = np.asarray(data.views), np.asarray(data.masks)

    def flat(a: np.ndarray) -> np.ndarray:  # (N, V, ...) -> (N * V, ...)
        return a.reshape(-1, *a.shape[2:])

    return Renders(flat(images[~keep]), flat(masks[~keep])), Renders(flat(images[keep]), flat(masks[keep]))


def _asdict(recipe: SegmenterRecipeConfig) -> dict:
    from configs.loader import to_dict

    return to_dict(recipe)
