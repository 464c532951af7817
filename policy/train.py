"""Behaviour cloning on recorded episodes (MCAP from ``lm-collect`` / ``lm-run --record``); ``lm-train``
(``training.cli``) is its command line.

The thesis' settings are the defaults: Adam with a learning rate of 1e-4, batch 8,
cross-entropy summed over the three heads. Episodes are split into training and held-out sets
(by episode, so no start leaks into both); per-head and all-three accuracy on the held-out set
pick the checkpoint. Like the thesis' Grounded SAM2 pipeline, the encoder can stay frozen and
its features be cached once (the default here: two CPU cores cannot train ResNet18 end to end
on 20k frames in reasonable time); ``--train-encoder`` trains it jointly as the thesis did on a
GPU.
"""

from __future__ import annotations

import random
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from configs.errors import UserError
from policy.checkpoint import save_checkpoint
from policy.config import PolicyConfig
from policy.model import NavigationPolicy, build_policy
from policy.token_errors import ErrorBank
from runtime.preprocess import stack_views
from runtime.recording import read_episode


@dataclass
class Dataset:
    """Prepared uint8 views (N, V, H, W, 3), goal index per sample, goal views, labels (N, 3).

    ``masks`` and ``goal_masks`` (bool, (N, V, H, W)): the recorded target masks, for gsam2-head.
    """

    views: np.ndarray
    goal_index: np.ndarray
    goals: np.ndarray
    labels: np.ndarray
    episode: np.ndarray
    masks: np.ndarray | None = None
    goal_masks: np.ndarray | None = None


def episode_files(paths: list[Path]) -> list[Path]:
    """The .mcap episodes in ``paths`` (directories or files); none is a clear error."""
    files = []
    for path in paths:
        files += sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    if not files:
        raise UserError(f"no .mcap episodes in {', '.join(map(str, paths))}: record some with lm-collect")
    return files


def load_episodes(paths: list[Path], order: tuple[str, ...], size: tuple[int, int], stride: int,
                  target_masks: bool = False) -> Dataset:
    """Every ``stride``-th step of each episode, plus its last two steps (where it stops).

    With ``target_masks`` the episodes must hold each view's target mask (``lm-collect
    --target-masks``), which come back as ``masks`` and ``goal_masks``, one bool per pixel.
    """
    files = episode_files(paths)
    mask_streams: tuple[str, ...] = ()
    if target_masks:
        from drivers.base import target_stream

        mask_streams = tuple(target_stream(v) for v in order)
        # One file says how they were recorded; a later gap names its views.
        if f"/goal/{mask_streams[0]}" not in read_episode(files[0], decode_images=False).topics:
            raise UserError(f"{files[0]} holds no target masks: gsam2-head trains on them, "
                            "record episodes with lm-collect --target-masks")

    def masks_of(frames) -> np.ndarray:
        return stack_views(frames, mask_streams, size)[..., 0] > 127

    streams = tuple(order) + mask_streams
    views, masks, goal_index, labels, episodes, goals, goal_masks, goal_keys = [], [], [], [], [], [], [], {}
    for number, file in enumerate(files):
        episode = read_episode(file)
        if set(streams) - set(episode.goal):
            raise UserError(f"{file} has no goal views for {', '.join(sorted(set(streams) - set(episode.goal)))}")
        key = episode.metadata.get("goal") or str(file)
        if key not in goal_keys:
            goal_keys[key] = len(goals)
            goals.append(stack_views(episode.goal, order, size))
            if mask_streams:
                goal_masks.append(masks_of(episode.goal))
        keep = set(range(0, len(episode.steps), stride)) | {len(episode.steps) - 1, len(episode.steps) - 2}
        for index in sorted(k for k in keep if 0 <= k < len(episode.steps)):
            classes = episode.classes[index]
            frames = episode.steps[index]
            if classes is None or set(streams) - set(frames):
                continue
            views.append(stack_views(frames, order, size))
            if mask_streams:
                masks.append(masks_of(frames))
            goal_index.append(goal_keys[key])
            labels.append(classes)
            episodes.append(number)
    return Dataset(np.stack(views), np.asarray(goal_index), np.stack(goals), np.asarray(labels, np.int64),
                   np.asarray(episodes), np.stack(masks) if mask_streams else None,
                   np.stack(goal_masks) if mask_streams else None)


def to_float(views: np.ndarray) -> torch.Tensor:
    """uint8 (..., V, H, W, 3) -> float (..., V, 3, H, W) in [0, 1], the policy's input."""
    tensor = torch.from_numpy(views).float().div_(255.0)
    return tensor.movedim(-1, -3)


@torch.no_grad()
def encode_all(model: NavigationPolicy, views: np.ndarray, batch: int = 16, progress=None) -> torch.Tensor:
    model.eval()
    out = []
    for start in range(0, len(views), batch):
        out.append(model.encode(to_float(views[start:start + batch])))
        if progress:
            progress(min(start + batch, len(views)), len(views))
    return torch.cat(out)


def encoder_key(config: PolicyConfig) -> dict:
    """The fields of the architecture that decide the encoder's features (not the head's)."""
    return {"encoder": config.encoder, "image_size": list(config.image_size), "views": list(config.views),
            "dinov2_layers": config.dinov2_layers, "gsam2_grid": list(config.gsam2_grid)}


def frozen_features(model: NavigationPolicy, data: Dataset, key: dict, cache: Path | None, log) -> tuple:
    """Encoder features of every sample and goal, computed once, or read from ``cache``."""
    if cache is not None and cache.is_file():
        saved = torch.load(cache, weights_only=True)
        if saved["key"] != key:
            raise UserError(f"feature cache {cache} was made for another data set, config or seed: delete it")
        log(f"loaded cached features of {len(saved['features'])} samples from {cache}")
        return saved["features"], saved["goal_tokens"]
    began = time.monotonic()
    features = encode_all(model, data.views, progress=lambda d, t: _bar("caching features", d, t))
    goal_tokens = encode_all(model, data.goals)
    sys.stderr.write("\n")
    log(f"cached frozen {key['encoder']['encoder']} features for {len(features)} samples in {time.monotonic() - began:.0f} s")
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"key": key, "features": features, "goal_tokens": goal_tokens}, cache)
    return features, goal_tokens


def grounded_training_features(data: Dataset, config: PolicyConfig, sam2_dir: str | Path | None, cache: Path | None,
                               log) -> tuple:
    """gsam2-head: tokens and boxes of every sample and goal from SAM2 and the recorded masks, or ``cache``."""
    from policy.grounded_features import grounded_features
    from policy.sam2 import load_sam2

    if data.masks is None:
        raise UserError("gsam2-head trains on recorded target masks: record episodes with lm-collect --target-masks")
    if sam2_dir is None:
        raise UserError("gsam2-head needs the SAM2 whose embeddings it reads: pass --sam2-dir (the one lm-export gets)")
    key = {"encoder": encoder_key(config), "samples": int(len(data.labels)), "sam2": str(Path(sam2_dir).resolve())}
    if cache is not None and cache.is_file():
        saved = torch.load(cache, weights_only=True)
        if saved["key"] != key:
            raise UserError(f"feature cache {cache} was made for another data set, config or SAM2: delete it")
        log(f"loaded cached gsam2 features of {len(saved['features'])} samples from {cache}")
        return saved["features"], saved["boxes"], saved["goal_tokens"], saved["goal_boxes"]
    began = time.monotonic()
    sam2 = load_sam2(sam2_dir)
    features, boxes = grounded_features(sam2, data.views, data.masks, config.gsam2_grid,
                                        progress=lambda d, t: _bar("SAM2 features", d, t))
    goal_tokens, goal_boxes = grounded_features(sam2, data.goals, data.goal_masks, config.gsam2_grid)
    sys.stderr.write("\n")
    log(f"computed masked SAM2 features for {len(features)} samples in {time.monotonic() - began:.0f} s "
        f"({float(boxes[:, 4].mean()):.0%} with the target in view)")
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"key": key, "features": features, "boxes": boxes, "goal_tokens": goal_tokens,
                    "goal_boxes": goal_boxes}, cache)
    return features, boxes, goal_tokens, goal_boxes


def accuracy(logits: torch.Tensor, labels: torch.Tensor) -> tuple[list[float], float]:
    predicted = logits.argmax(-1)
    per_head = (predicted == labels).float().mean(0).tolist()
    return per_head, float((predicted == labels).all(-1).float().mean())


def check_token_noise(sigma: float, what: str = "token noise") -> None:
    if sigma < 0:
        raise UserError(f"{what} {sigma} is negative: pass 0 (off) or a positive scale such as 0.2")


def train(data: Dataset, config: PolicyConfig, epochs: int, batch_size: int, lr: float, holdout: float, seed: int,
          train_encoder: bool, out: Path, resnet_weights=None, dinov2_dir=None, log=print,
          cache: Path | None = None, normalise_tokens: bool = True, sam2_dir: str | Path | None = None,
          token_noise: float = 0.0, int8_noise: float = 0.0,
          int8_errors: Callable[[NavigationPolicy, Dataset, np.ndarray], ErrorBank] | None = None) -> dict:
    """Behaviour cloning of ``config``'s head on ``data``; the best held-out epoch is saved to ``out``.

    ``token_noise`` adds Gaussian noise of that many token standard deviations (per channel) to
    the current and goal tokens of every training batch, never to the held-out check: a head
    trained so keeps its decisions when an int8 encoder perturbs the tokens slightly, where a head
    trained without it flips near-tie decisions (lm-export --precision int8 checks agreement).
    ``int8_noise`` adds that many times a real int8 token error to each training view's tokens, after
    the Gaussian noise: one row of the bank that ``int8_errors(model, data, train_index)`` measures on
    training samples only (``lm-train`` passes ``training.int8_noise``: the frozen encoder quantized
    as lm-export does).
    """
    check_token_noise(token_noise)
    check_token_noise(int8_noise, "int8 noise")
    random.seed(seed)
    torch.manual_seed(seed)
    np.random.seed(seed)
    model = build_policy(config, resnet_weights=resnet_weights, dinov2_dir=dinov2_dir)
    episodes = sorted(set(data.episode.tolist()))
    random.Random(seed).shuffle(episodes)
    held = set(episodes[: max(1, int(round(len(episodes) * holdout)))]) if holdout > 0 else set()
    is_held = np.isin(data.episode, list(held))
    train_idx, held_idx = np.flatnonzero(~is_held), np.flatnonzero(is_held)
    if len(train_idx) == 0:
        raise UserError("no training samples left after the held-out split: record more episodes")
    labels = torch.from_numpy(data.labels)
    log(f"{len(data.labels)} samples from {len(episodes)} episodes: {len(train_idx)} train, {len(held_idx)} held out")

    boxes = goal_boxes = bank = None
    if config.encoder == "gsam2-head":
        features, boxes, goal_tokens, goal_boxes = grounded_training_features(data, config, sam2_dir, cache, log)
        if normalise_tokens:
            model.set_token_statistics(features[np.sort(np.random.default_rng(seed).permutation(train_idx)[:1024])])

        def tokens_for(index):
            return features[index]

        parameters = list(model.parameters())
    elif train_encoder:
        def tokens_for(index):
            return model.encode(to_float(data.views[index]))

        goal_tokens = None
        if normalise_tokens:
            with torch.no_grad():
                model.set_token_statistics(tokens_for(np.sort(np.random.default_rng(seed).permutation(train_idx)[:64])))
        parameters = [p for p in model.parameters() if p.requires_grad]
    else:
        key = {"encoder": encoder_key(config), "samples": int(len(data.labels)), "seed": seed,
               "encoder_weights": str(resnet_weights or dinov2_dir or "random")}
        features, goal_tokens = frozen_features(model, data, key, cache, log)
        if normalise_tokens:
            sample = np.random.default_rng(seed).permutation(train_idx)[:1024]
            model.set_token_statistics(features[np.sort(sample)])
        for param in model.encoder.parameters() if model.encoder is not None else []:
            param.requires_grad_(False)
        if int8_noise:
            if int8_errors is None:
                raise UserError("int8 noise needs the int8 encoder's token errors: train with lm-train --int8-noise")
            began = time.monotonic()
            bank = int8_errors(model, data, train_idx)
            log(f"int8 token errors of {bank.error_samples} training samples ({bank.method} calibration on "
                f"{bank.calibration_samples}): rms {bank.rms(model.token_std):.3f} token stds, added x{int8_noise} "
                f"to the training tokens ({time.monotonic() - began:.0f} s)")

        def tokens_for(index):
            return features[index]

        parameters = [p for n, p in model.named_parameters() if not n.startswith("encoder.")]

    if int8_noise and bank is None:
        raise UserError("--int8-noise models the int8 error of a frozen encoder's cached features: drop it with "
                        "--train-encoder or a gsam2-head")

    def goals_for(index):
        if goal_tokens is not None:
            return goal_tokens[data.goal_index[index]]
        return model.encode(to_float(data.goals[data.goal_index[index]]))

    def noisy(tokens: torch.Tensor) -> torch.Tensor:
        if token_noise:
            tokens = tokens + token_noise * model.token_std.view(1, 1, -1, 1, 1) * torch.randn_like(tokens)
        return tokens + int8_noise * bank.draw(tokens) if bank is not None else tokens

    def head_for(index, training: bool = False):
        """Logits of samples ``index``: tokens of current and goal, and the object boxes of a gsam2 head."""
        extra = (boxes[index], goal_boxes[data.goal_index[index]]) if config.box_inputs else ()
        current, goal = tokens_for(index), goals_for(index)
        if training and (token_noise or bank is not None):
            current, goal = noisy(current), noisy(goal)
        return model.head(current, goal, *extra)

    optimiser = torch.optim.Adam(parameters, lr=lr)
    loss_fn = nn.CrossEntropyLoss()
    history = []
    best = (-1.0, None)
    for epoch in range(1, epochs + 1):
        model.train()
        if not train_encoder and model.encoder is not None:
            model.encoder.eval()  # frozen BatchNorm statistics
        order = np.random.permutation(train_idx)
        total, batches, correct = 0.0, 0, []
        for start in range(0, len(order), batch_size):
            index = order[start:start + batch_size]
            logits = head_for(index, training=True)
            target = labels[index]
            loss = sum(loss_fn(logits[:, head], target[:, head]) for head in range(3))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item()
            batches += 1
            correct.append((logits.argmax(-1) == target).all(-1).float().mean().item())
            _bar(f"epoch {epoch}/{epochs}", start + len(index), len(order), f"loss {total / batches:.3f}")
        model.eval()
        held_heads, held_all = [float("nan")] * 3, float("nan")
        if len(held_idx):
            with torch.no_grad():
                logits = torch.cat([head_for(held_idx[s:s + 64]) for s in range(0, len(held_idx), 64)])
            held_heads, held_all = accuracy(logits, labels[held_idx])
        record = {"epoch": epoch, "loss": total / batches, "train_all_three": float(np.mean(correct)),
                  "held_out_per_head": held_heads, "held_out_all_three": held_all}
        history.append(record)
        sys.stderr.write("\n")
        log(f"epoch {epoch}: loss {record['loss']:.3f}, held-out x/y/yaw "
            + "/".join(f"{a:.2f}" for a in held_heads) + f", all three {held_all:.2f}")
        score = held_all if len(held_idx) else -record["loss"]
        if score > best[0]:
            best = (score, epoch)
            save_checkpoint(model, out)
    return {"history": history, "best_epoch": best[1], "samples": int(len(data.labels)), "token_noise": token_noise,
            "int8_noise": int8_noise,
            "train_samples": int(len(train_idx)), "held_out_samples": int(len(held_idx)), "checkpoint": str(out)}


def _bar(title: str, done: int, total: int, extra: str = "") -> None:
    width = 30
    filled = int(width * done / max(1, total))
    sys.stderr.write(f"\r{title} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {extra}")
    sys.stderr.flush()


def plot_history(history: list[dict], path: Path) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    epochs = [h["epoch"] for h in history]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.plot(epochs, [h["loss"] for h in history])
    left.set_title("training loss (sum of three heads)")
    left.set_xlabel("epoch")
    right.plot(epochs, [h["train_all_three"] for h in history], label="train, all three")
    right.plot(epochs, [h["held_out_all_three"] for h in history], label="held out, all three")
    for head, name in enumerate("x y yaw".split()):
        right.plot(epochs, [h["held_out_per_head"][head] for h in history], linestyle=":", label=f"held out, {name}")
    right.set_ylim(0, 1)
    right.legend(fontsize=8)
    right.set_title("accuracy")
    right.set_xlabel("epoch")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
