"""The bundle on the robot: stepping its onnxruntime sessions as the manifest's contract says.

``Policy.load`` verifies the manifest (format, sha256 of each graph), opens the sessions
(``runtime.sessions``: providers, options, input names and shapes), and warms up. On an Intel
CPU, the ``onnxruntime-openvino`` build's OpenVINO provider runs a static-int8 bundle's step
about 1.4x faster than onnxruntime's own CPU kernels (docs/int8.md, "OpenVINO").
``set_goal`` encodes the goal views once per episode; ``step`` reuses those tokens.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from configs.errors import UserError
from runtime import int8_kernels
from runtime.manifest import Manifest, verify_bundle
from runtime.preprocess import stack_views
from runtime.sessions import open_sessions
from runtime.settings import InferenceConfig


def decision_margin(logits: np.ndarray) -> np.ndarray:
    """Logits (..., 3 heads, 3 classes) -> how far each decision is from a tie (...): the smallest,
    over the heads, of the gap between a head's two best logits. An int8 encoder's token error moves
    logits by about 0.1; decisions closer than that are the ones it flips."""
    best = np.sort(np.asarray(logits), axis=-1)
    return (best[..., -1] - best[..., -2]).min(axis=-1)


def falls_back(logits: np.ndarray, margin: float) -> bool:
    """Whether an int8 bundle with this fallback margin steps fp32 for a step with these (3, 3) logits:
    the one rule that the runtime steps by and lm-export's checks judge."""
    return bool(decision_margin(logits) < margin)


@dataclass(frozen=True)
class Decision:
    """One step's output: raw logits (3, 3), per-head probabilities, and the chosen classes."""

    logits: np.ndarray
    probabilities: np.ndarray
    classes: tuple[int, int, int]

    @property
    def confidence(self) -> float:
        """The smallest of the three heads' top-class probabilities."""
        return float(self.probabilities.max(axis=-1).min())

    @classmethod
    def from_logits(cls, logits: np.ndarray) -> "Decision":
        shifted = logits - logits.max(axis=-1, keepdims=True)
        exp = np.exp(shifted)
        probs = exp / exp.sum(axis=-1, keepdims=True)
        classes = tuple(int(c) for c in logits.argmax(axis=-1))
        return cls(logits=logits, probabilities=probs, classes=classes)  # type: ignore[arg-type]


class BundleRunner:
    """What every runner of a bundle exposes to the loop and the CLI."""

    manifest: Manifest
    _sessions: dict[str, ort.InferenceSession]
    # Per int8 graph: its convolutions moved to onnxruntime's QGEMM kernel (runtime/int8_kernels.py).
    int8_routing: dict[str, int8_kernels.Routing] = {}
    # An int8 bundle's fp32 fallback (0 = none): its margin, and the steps since ``reset_counts``.
    fallback_margin: float = 0.0
    steps: int = 0
    fallback_steps: int = 0

    def reset_counts(self) -> None:
        """Count steps (and fallback steps) from here, e.g. after the start-up check."""
        self.steps = self.fallback_steps = 0

    @property
    def providers(self) -> dict[str, str]:
        """The execution provider each session really runs on."""
        return {name: session.get_providers()[0] for name, session in self._sessions.items()}

    @property
    def provider(self) -> str:
        """The provider of the session that does most of a step's work (the first one opened)."""
        return next(iter(self._sessions.values())).get_providers()[0]

    @property
    def views(self) -> tuple[str, ...]:
        return self.manifest.views

    @property
    def streams(self) -> tuple[str, ...]:
        """The camera streams ``prepare`` needs: the views (and, for oracle grounding, their masks)."""
        return self.views

    @property
    def oracle(self) -> bool:
        """True when the target's masks come from the simulator, not the bundle (grounding.source=oracle)."""
        return False

    def restart(self) -> None:
        """Forget what earlier steps left behind (nothing for a plain bundle); the goal is kept."""

    def at_goal(self) -> bool:
        """The bundle's own goal check (grounding.goal_check): an image bundle has none."""
        return False


class Policy(BundleRunner):
    """A loaded, verified bundle ready to step; the robot side of ``lm-export``'s output.

    Where the bundle has ``step.onnx`` and ``goal.onnx`` (and ``inference.step_graph`` is on), a
    step is one run of the step session with the goal state that ``set_goal`` computed; otherwise
    the encoder and head sessions run in turn with the goal tokens.
    """

    def __init__(self, bundle: Path, manifest: Manifest, sessions: dict[str, ort.InferenceSession]) -> None:
        self.bundle = bundle
        self.manifest = manifest
        self._sessions = sessions
        self._goal: dict[str, np.ndarray] | None = None
        self.prompt: str | None = None
        self._pool: ThreadPoolExecutor | None = None  # resizes the views (inference.preprocess_threads)
        io = manifest.raw.get("io_names", {})
        self._encoder_input = io.get("encoder", {}).get("input", "views")
        self._head_inputs = tuple(io.get("head", {}).get("inputs", ("current_tokens", "goal_tokens")))
        self.step_graph = "step" in sessions
        # An int8 bundle's fp32 fallback, where it was opened: stepped where int8's decision is a near tie.
        self._fallback = next((sessions[name] for name in ("fallback_step", "fallback_encoder") if name in sessions), None)
        self.fallback_margin = manifest.fallback_margin if self._fallback is not None else 0.0
        self._goal32: dict[str, np.ndarray] | None = None
        self.steps = self.fallback_steps = 0
        if self.step_graph:
            self._goal_input = io["goal"]["input"]
            self._goal_names = tuple(io["goal"]["outputs"])
            self._step_input = io["step"]["inputs"][0]
            self._step_outputs = tuple(io["step"]["outputs"])  # logits, the views' tokens
            # The step graph also returns its views' tokens, which the goal state does not change:
            # ``encode`` feeds it this zero state (batch dimensions as 1).
            self._zero_state = {spec["name"]: np.zeros([1 if isinstance(d, str) else int(d) for d in spec["shape"]],
                                                       np.float32)
                                for spec in manifest.graphs["step"].inputs if spec["name"] in self._goal_names}

    @classmethod
    def load(cls, bundle: str | Path, config: InferenceConfig | None = None) -> "Policy":
        config = config or InferenceConfig()
        bundle = Path(bundle)
        manifest = verify_bundle(bundle)
        if manifest.encoder == "gsam2-head":
            raise UserError(
                f"{bundle} is a gsam2-head bundle without its Grounded SAM2 first stage: "
                "re-export it with lm-export --sam2-dir DIR --detector-dir DIR"
            )
        if "encoder" not in manifest.graphs or "head" not in manifest.graphs:
            raise UserError(f"{bundle} lacks an encoder or head graph: re-export the bundle")
        fused = config.step_graph and {"step", "goal"} <= set(manifest.graphs)
        names: tuple[str, ...] = ("step", "goal") if fused else ("encoder", "head")
        if config.int8_fallback and manifest.fallback_margin:
            fallback = "fallback_step" if fused else "fallback_encoder"
            if fallback not in manifest.graphs:
                raise UserError(f"{bundle}'s manifest has a fallback margin but no {fallback} graph: re-export the bundle")
            names += (fallback,)
        routing: dict[str, int8_kernels.Routing] = {}
        sessions = open_sessions(bundle, manifest, names, config, routing)
        policy = cls(bundle, manifest, sessions)
        policy.int8_routing = routing
        threads = config.preprocess_threads or min(len(manifest.views), os.cpu_count() or 1)
        if threads > 1:
            policy._pool = ThreadPoolExecutor(threads, thread_name_prefix="lm-preprocess")
        policy.warm_up(config.warmup_runs)
        return policy

    @property
    def image_size(self) -> tuple[int, int]:
        return self.manifest.image_size

    def warm_up(self, runs: int) -> None:
        height, width = self.image_size
        views = np.zeros((len(self.views), height, width, 3), np.uint8)
        goal, goal32, counts = self._goal, self._goal32, (self.steps, self.fallback_steps)
        for _ in range(runs):
            self._set_goal_views(views)
            self.infer(views)
            if self._fallback is not None:
                self._logits(views, fallback=True)
        self._goal, self._goal32 = goal, goal32
        self.steps, self.fallback_steps = counts

    def _views_session(self, fallback: bool = False) -> ort.InferenceSession:
        """The session that takes the views: step (or encoder), or the int8 bundle's fp32 fallback of it."""
        return self._fallback if fallback else self._sessions["step" if self.step_graph else "encoder"]

    def encode(self, views: np.ndarray, fallback: bool = False) -> np.ndarray:
        """(V, H, W, 3) uint8 views in the manifest's order -> tokens (1, V, C, h, w) (the fp32 fallback's)."""
        if self.step_graph:
            session = self._views_session(fallback)
            return session.run([self._step_outputs[1]], {self._step_input: views, **self._zero_state})[0]
        tokens = self._views_session(fallback).run(None, {self._encoder_input: views})[0]
        return tokens.reshape(1, *self.manifest.token_shape)

    def _goal_of(self, tokens: np.ndarray) -> dict[str, np.ndarray]:
        if self.step_graph:
            return dict(zip(self._goal_names, self._sessions["goal"].run(list(self._goal_names),
                                                                          {self._goal_input: tokens})))
        return {self._head_inputs[1]: tokens}

    def _set_goal_views(self, views: np.ndarray) -> None:
        self._goal = self._goal_of(self.encode(views))
        # The fallback steps with the fp32 goal, so that its decisions are the fp32 bundle's.
        self._goal32 = self._goal_of(self.encode(views, fallback=True)) if self._fallback is not None else None

    def prepare(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        """Camera images by view name -> the encoder's input."""
        return stack_views(images, self.views, self.image_size, self._pool)

    def set_goal(self, goal_views: Mapping[str, np.ndarray], prompt: str | None = None) -> None:
        """Encode the goal views once for this episode (and, with the step graph, the head's goal-only work)."""
        self._set_goal_views(self.prepare(goal_views))
        self.prompt = prompt

    @property
    def has_goal(self) -> bool:
        return self._goal is not None

    def _logits(self, views: np.ndarray, fallback: bool = False) -> np.ndarray:
        goal = self._goal32 if fallback else self._goal
        if self.step_graph:
            return self._views_session(fallback).run([self._step_outputs[0]], {self._step_input: views, **goal})[0]
        return self._sessions["head"].run(None, {self._head_inputs[0]: self.encode(views, fallback=fallback), **goal})[0]

    def infer(self, views: np.ndarray) -> np.ndarray:
        """Prepared current views -> raw logits, as the graph returns them (an int8 bundle's fp32
        fallback's where the int8 decision is closer to a tie than the bundle's margin)."""
        if self._goal is None:
            raise RuntimeError("set_goal() must be called before step()")
        logits = self._logits(views)
        self.steps += 1
        if self._fallback is not None and falls_back(logits[0], self.fallback_margin):
            logits = self._logits(views, fallback=True)
            self.fallback_steps += 1
        return logits

    def step(self, images: Mapping[str, np.ndarray]) -> Decision:
        """Camera images -> the decision, with the goal state of ``set_goal``."""
        logits = self.infer(self.prepare(images))
        return Decision.from_logits(np.asarray(logits)[0])
