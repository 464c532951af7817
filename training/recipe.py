"""``lm-train --recipe object-centric``: the object-geometry policy from nothing, on this machine.

1. Collect: the expert drives randomised worlds (``sim.procedural``, and MAP 1, the training room)
   from random starts around each world's own goal, with random perturbation bursts so that the
   states off the expert's path are labelled too; each step's masks (the simulator's, with mask
   noise on a share of the episodes) become geometry features (``runtime.geometry``), labelled
   with the expert's classes.
2. Train the geometry head on them (standardised features, cross-entropy on the three heads).
3. DAgger, ``dagger_rounds`` times: roll the current head out in new randomised worlds (the
   expert takes over with probability ``dagger_beta`` a step, perturbations as before), label every
   visited state with the expert, aggregate, retrain.
4. Select: each round's head is driven closed loop in ``holdout_worlds`` held-out randomised
   worlds (seeds no collection uses), once with exact masks and once with mask noise; the best by
   relaxed, then strict success over both is written.

The randomised worlds hold other chairs (``sim.procedural``): each step's masks are every chair's,
and the tracker (``runtime.target_track``, the ``tracking:`` settings of configs/runtime.yaml)
keeps the goal's chair among them by place and appearance in the rendered views, exactly as
``GeometryPolicy`` does on the robot with a category segmenter's masks. With ``rig: spot``
(``lm-train --rig spot``) every mask comes from Spot's five body cameras, made into the four views
by the driver's own code (``sim/spot_rig.py``), and the checkpoint's geometry records that rig.

MAPs 2-5 are never touched: not for collection, statistics or selection.
"""

from __future__ import annotations

import multiprocessing
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from training.settings import RecipeConfig

#: Seeds of the held-out selection worlds start here; collection seeds stay below it.
HOLDOUT_SEED_BASE = 1_000_000
RECIPES = ("object-centric", "segmenter")
FIELDS = ("current", "goal", "labels")


@dataclass
class Episodes:
    """Aggregated samples: current and goal features (N, F), expert classes (N, 3)."""

    current: np.ndarray
    goal: np.ndarray
    labels: np.ndarray

    @classmethod
    def join(cls, parts: list[dict]) -> "Episodes":
        parts = [p for p in parts if len(p["labels"])]
        return cls(*(np.concatenate([p[k] for p in parts]) for k in FIELDS))

    def __add__(self, other: "Episodes") -> "Episodes":
        return Episodes(*(np.concatenate([getattr(self, k), getattr(other, k)]) for k in FIELDS))

    def __len__(self) -> int:
        return len(self.labels)


# -- the worker side: one process renders, computes features and drives the kinematics --------
_WORKER: dict = {}


def _init_worker(sim_config, recipe: RecipeConfig, spec, policy_bytes: bytes | None) -> None:
    import torch

    torch.set_num_threads(1)
    _WORKER.update(config=sim_config, recipe=recipe, spec=spec, renderers={}, policy=None, rig=recipe_rig(recipe))
    if policy_bytes is not None:
        from policy.checkpoint import load_checkpoint

        with tempfile.TemporaryDirectory(prefix="lastmeter-recipe-") as tmp:
            path = Path(tmp) / "policy.pt"
            path.write_bytes(policy_bytes)
            _WORKER["policy"] = load_checkpoint(path)[0]


def recipe_rig(recipe: RecipeConfig):
    """Spot's rig (``sim.spot_rig.SpotRig``) at the recipe's camera size, or None for the mock's."""
    if recipe.rig != "spot":
        return None
    from sim.spot_rig import SpotRig

    return SpotRig(image_size=tuple(recipe.spot_image_size))


def recipe_spec(recipe: RecipeConfig):
    """The geometry features' cameras the head learns from: the mock's or Spot's rig."""
    from sim.rig import mock_geometry_spec

    rig = recipe_rig(recipe)
    return rig.spec if rig is not None else mock_geometry_spec()


def _renderer(kind: str):
    """(renderer, world) for ``map1`` or ``random`` episodes, one per worker process."""
    size, rig = tuple(_WORKER["recipe"].image_size), _WORKER["rig"]
    if kind != "map1":
        if rig is not None:
            if "random" not in _WORKER["renderers"]:
                from sim.procedural import OTHER_CHAIR_BODIES, scene_path

                _WORKER["renderers"]["random"] = (rig.renderer(scene_path(), others=OTHER_CHAIR_BODIES), None)
            return _WORKER["renderers"]["random"]
        from sim.procedural import procedural_renderer

        return procedural_renderer(size), None
    if kind not in _WORKER["renderers"]:
        from sim.scene import SceneRenderer
        from sim.world import load_world

        world = load_world("map1")
        renderer = (rig.renderer(world.scene, target_body=world.target_body) if rig is not None
                    else SceneRenderer(world.scene, size, target_body=world.target_body))
        _WORKER["renderers"][kind] = (renderer, world)
    return _WORKER["renderers"][kind]


def _world(kind: str, seed: int):
    """(renderer, goal pose) of one episode's world, made ready to render."""
    renderer, world = _renderer(kind)
    if kind == "map1":
        return renderer, world.goal_pose(renderer.body_pose(world.target_body))
    from sim.procedural import RandomWorld

    random_world = RandomWorld.sample(seed)
    random_world.apply(renderer)
    return renderer, random_world.goal_pose


def run_episode(task: tuple) -> dict:
    """One episode in a worker: (kind, seed, episode id, mode) -> samples and the final pose error.

    ``mode``: ``expert`` (the expert acts, with perturbations), ``dagger`` (the worker's policy
    acts, the expert with probability ``dagger_beta``), ``policy`` (the policy alone, no noise or
    perturbation: the held-out closed-loop check), ``policy-noise`` (the same with mask noise).
    The masks are followed over steps as on the robot (``runtime.target_track``).
    """
    import torch

    from runtime.geometry import geometry_features
    from runtime.manifest import STOP_ACTION
    from runtime.target_track import TargetTracker
    from sim.expert import expert_classes, rollout
    from sim.mask_noise import noisy_masks
    from sim.metrics import pose_error
    from sim.procedural import random_start

    kind, seed, episode, mode = task
    config, recipe, spec, policy = _WORKER["config"], _WORKER["recipe"], _WORKER["spec"], _WORKER["policy"]
    rng = np.random.default_rng([seed, episode, 17])
    renderer, goal = _world(kind, seed)
    noise = mode == "policy-noise" or (mode != "policy" and rng.random() < recipe.noise_share)
    tracker = TargetTracker(spec, config.tracking)
    acting = mode.startswith("policy")

    def seen_at(pose, goal_views: bool = False) -> tuple[dict, dict]:
        """The views and every chair's masks, as a category segmenter gives them to the tracker."""
        rig = _WORKER["rig"]
        if rig is not None:
            images, masks = rig.views(renderer, *pose), rig.target_masks(renderer, *pose, category=True)
        else:
            images, masks = renderer.render_with_masks(*pose, category=True)
        if noise:  # as lm-eval --mask-noise: the goal views' masks are never dropped
            masks = noisy_masks(masks, replace(config.mask_noise, drop_view_p=0.0) if goal_views else config.mask_noise, rng)
        return {v: m if m.any() else None for v, m in masks.items()}, {v: images[v] for v in spec.views}

    def features(pose) -> np.ndarray:
        return geometry_features(tracker.update(*seen_at(pose)), spec)

    # the goal's chair fixes the target's identity; the other chairs are left out of the features
    goal_features = geometry_features(tracker.set_goal(*seen_at(goal, goal_views=True)), spec)
    start = random_start(goal, rng, recipe.start_radius_m).pose
    current, labels = [], []
    burst = [0, STOP_ACTION]

    def decide(step: int, pose) -> tuple[int, int, int]:
        feats = features(pose)
        label = expert_classes(pose, goal, config.expert)
        current.append(feats)
        labels.append(label)
        if not acting and burst[0] > 0:
            burst[0] -= 1
            return burst[1]
        if not acting and rng.random() < recipe.perturb_p:
            burst[0], burst[1] = int(rng.integers(1, recipe.perturb_steps + 1)) - 1, tuple(int(c) for c in rng.integers(0, 3, 3))
            return burst[1]
        if mode == "expert" or (mode == "dagger" and rng.random() < recipe.dagger_beta):
            return label
        with torch.no_grad():
            logits = policy(torch.from_numpy(feats[None]), torch.from_numpy(goal_features[None]))
        return tuple(int(c) for c in logits[0].argmax(-1))

    final = start
    for _, _, pose, _, command in rollout(start, config, decide, recipe.max_steps):
        final = pose
        if command is None:
            break
    error = pose_error(final, goal)
    count = len(labels)
    return {"current": np.asarray(current, np.float32).reshape(count, spec.size),
            "goal": np.repeat(goal_features[None], count, 0).astype(np.float32),
            "labels": np.asarray(labels, np.int64).reshape(count, 3),
            "translation_m": error.translation_m, "rotation_deg": error.rotation_deg}


# -- the driver side ------------------------------------------------------------------------
def _episodes(tasks: list[tuple], sim_config, recipe: RecipeConfig, spec, policy_bytes: bytes | None,
              say: Callable[[str], None], what: str) -> list[dict]:
    began = time.monotonic()
    args = (sim_config, recipe, spec, policy_bytes)
    if recipe.workers > 1:
        with multiprocessing.get_context("spawn").Pool(recipe.workers, _init_worker, args) as pool:
            results = pool.map(run_episode, tasks, chunksize=4)
    else:
        _init_worker(*args)
        results = [run_episode(t) for t in tasks]
    steps = sum(len(r["labels"]) for r in results)
    say(f"{what}: {len(tasks)} episodes, {steps} steps in {time.monotonic() - began:.0f} s")
    return results


def _policy_bytes(model) -> bytes:
    from policy.checkpoint import save_checkpoint

    with tempfile.TemporaryDirectory(prefix="lastmeter-recipe-") as tmp:
        return save_checkpoint(model, Path(tmp) / "policy.pt").read_bytes()


def fit(model, data: Episodes, epochs: int, recipe: RecipeConfig, rng: np.random.Generator) -> float:
    """Train the head on ``data`` for ``epochs``; returns the last epoch's mean loss."""
    import torch

    current, goal = torch.from_numpy(data.current), torch.from_numpy(data.goal)
    labels = torch.from_numpy(data.labels)
    optimiser = torch.optim.Adam(model.parameters(), lr=recipe.lr)
    loss_fn = torch.nn.CrossEntropyLoss()
    model.train()
    mean = 0.0
    for _ in range(epochs):
        order = torch.from_numpy(rng.permutation(len(data)))
        total = 0.0
        for start in range(0, len(order), recipe.batch_size):
            batch = order[start:start + recipe.batch_size]
            logits = model(current[batch], goal[batch])
            loss = loss_fn(logits.reshape(-1, 3), labels[batch].reshape(-1))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(batch)
        mean = total / len(data)
    model.eval()
    return mean


def step_accuracy(model, data: Episodes) -> float:
    """All-three-heads agreement with the expert's labels on ``data``."""
    import torch

    with torch.no_grad():
        predicted = model(torch.from_numpy(data.current), torch.from_numpy(data.goal)).argmax(-1).numpy()
    return float((predicted == data.labels).all(-1).mean())


def closed_loop(results: list[dict]) -> dict:
    from sim.metrics import RELAXED, STRICT

    def share(limits) -> float:
        return float(np.mean([r["translation_m"] <= limits[0] and abs(r["rotation_deg"]) <= limits[1] for r in results]))

    return {"relaxed": share(RELAXED), "strict": share(STRICT), "episodes": len(results)}


def object_centric(out: Path, recipe: RecipeConfig, sim_config, say: Callable[[str], None]) -> dict:
    """Run the whole recipe and write the selected checkpoint to ``out``; returns its history."""
    import torch

    from policy.checkpoint import save_checkpoint
    from policy.config import PolicyConfig
    from policy.model import build_policy
    began = time.monotonic()
    torch.manual_seed(recipe.seed)
    rng = np.random.default_rng(recipe.seed)
    spec = recipe_spec(recipe)
    config = PolicyConfig(encoder="geometry", geometry=spec, views=spec.views, image_size=tuple(recipe.image_size),
                          hidden_dim=recipe.hidden_dim, decoder_layers=recipe.decoder_layers)
    model = build_policy(config)
    next_seed = [recipe.seed * 100_000]

    def tasks(count: int, mode: str) -> list[tuple]:
        out_tasks = []
        for _ in range(count):
            seed = next_seed[0]
            next_seed[0] += 1
            kind = "map1" if rng.random() < recipe.map1_share else "random"
            out_tasks.append((kind, seed, seed, mode))
        return out_tasks

    holdout = [("random", HOLDOUT_SEED_BASE + recipe.seed * 1000 + i, HOLDOUT_SEED_BASE + i, "policy")
               for i in range(recipe.holdout_worlds)]
    noisy_holdout = [(k, s, e, "policy-noise") for k, s, e, _ in holdout]
    held_out_steps = Episodes.join(_episodes([(k, s, e, "expert") for k, s, e, _ in holdout], sim_config, recipe, spec,
                                             None, say, "held-out expert steps"))
    data = Episodes.join(_episodes(tasks(recipe.episodes, "expert"), sim_config, recipe, spec, None, say,
                                   "expert collection"))
    model.set_feature_statistics(torch.from_numpy(data.current))
    history, best = [], None
    for round_index in range(recipe.dagger_rounds + 1):
        loss = fit(model, data, recipe.epochs if round_index == 0 else recipe.round_epochs, recipe, rng)
        policy_bytes = _policy_bytes(model)
        driven = _episodes(holdout + noisy_holdout, sim_config, recipe, spec, policy_bytes, say,
                           f"round {round_index} held-out closed loop")
        check = closed_loop(driven)
        clean, noisy = closed_loop(driven[:len(holdout)]), closed_loop(driven[len(holdout):])
        entry = {"round": round_index, "samples": len(data), "loss": loss,
                 "held_out_step_accuracy": step_accuracy(model, held_out_steps), **{f"held_out_{k}": v for k, v in check.items()},
                 **{f"held_out_clean_{k}": clean[k] for k in ("relaxed", "strict")},
                 **{f"held_out_noisy_{k}": noisy[k] for k in ("relaxed", "strict")},
                 "elapsed_s": time.monotonic() - began}
        history.append(entry)
        say(f"round {round_index}: {len(data)} samples, loss {loss:.3f}, held-out step accuracy "
            f"{entry['held_out_step_accuracy']:.3f}, held-out closed loop relaxed {check['relaxed']:.1%} "
            f"strict {check['strict']:.1%} (exact masks {clean['relaxed']:.1%} / {clean['strict']:.1%}, "
            f"with mask noise {noisy['relaxed']:.1%} / {noisy['strict']:.1%})")
        if best is None or (check["relaxed"], check["strict"]) >= best[0]:  # ties: the later, larger-data round
            best = ((check["relaxed"], check["strict"]), round_index, {k: v.clone() for k, v in model.state_dict().items()})
        if round_index == recipe.dagger_rounds:
            break
        visited = Episodes.join(_episodes(tasks(recipe.dagger_episodes, "dagger"), sim_config, recipe, spec,
                                          policy_bytes, say, f"DAgger round {round_index + 1}"))
        data = data + visited
    model.load_state_dict(best[2])
    save_checkpoint(model, out)
    return {"recipe": "object-centric", "selected_round": best[1], "history": history,
            "wall_time_s": time.monotonic() - began, "config": config.to_dict(), "settings": _asdict(recipe)}


def _asdict(recipe: RecipeConfig) -> dict:
    from configs.loader import to_dict

    return to_dict(recipe)

