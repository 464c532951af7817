"""The bundle on the robot: onnxruntime sessions that honour the manifest's contract.

``Policy.load`` verifies the manifest (format, sha256 of each graph, input names and shapes),
opens the sessions with the configured providers, reports which provider each session really
got (onnxruntime falls back to CPU silently when CUDA/TensorRT libraries are missing), and warms
up. On an Intel CPU, the ``onnxruntime-openvino`` build's OpenVINO provider runs a static-int8
bundle's step about 1.4x faster than onnxruntime's own CPU kernels (README, "OpenVINO").
``set_goal`` encodes the goal views once per episode; ``step`` reuses those tokens.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from runtime import int8_kernels
from runtime.errors import UserError
from runtime.manifest import Manifest, verify_bundle
from runtime.preprocess import stack_views
from runtime.settings import InferenceConfig

log = logging.getLogger(__name__)

_OPT_LEVELS = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}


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


def session_options(config: InferenceConfig) -> ort.SessionOptions:
    options = ort.SessionOptions()
    options.graph_optimization_level = _OPT_LEVELS[config.optimization]
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    if config.threads:
        options.intra_op_num_threads = config.threads
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if config.spinning else "0")
    options.log_severity_level = 3
    return options


GPU_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider")
OPENVINO = "OpenVINOExecutionProvider"
CPU = "CPUExecutionProvider"


def provider_name(provider: str | tuple[str, dict]) -> str:
    """A provider list entry's name: the entry itself, or the name of a (name, options) pair."""
    return provider if isinstance(provider, str) else provider[0]


def openvino_options(config: InferenceConfig) -> dict[str, str]:
    """OpenVINO in fp32 arithmetic around the bundle's own int8 parts: left alone, its CPU plugin
    computes in bf16 on CPUs with AMX, which the bundle's checks against fp32 never saw."""
    options = {"device_type": config.openvino_device, "precision": "FP32"}
    if config.threads:
        options["num_of_threads"] = str(config.threads)
    return options


def provider_list(config: InferenceConfig, precision: str = "fp32") -> list:
    """The configured providers that this onnxruntime build has, with their options.

    An fp16 bundle turns on TensorRT's fp16 kernels, and is refused where no GPU provider is
    left: onnxruntime's CPU provider has no fast fp16 kernels.
    """
    available = set(ort.get_available_providers())
    chosen = []
    for name in config.providers:
        if name not in available:
            log.info("execution provider %s is not in this onnxruntime build: skipped", name)
            continue
        if name == "TensorrtExecutionProvider" and (config.trt_cache_dir or precision == "fp16"):
            options: dict[str, object] = {"trt_fp16_enable": True} if precision == "fp16" else {}
            if config.trt_cache_dir:
                options.update(trt_engine_cache_enable=True, trt_engine_cache_path=config.trt_cache_dir)
            chosen.append((name, options))
        elif name == OPENVINO:
            chosen.append((name, openvino_options(config)))
        else:
            chosen.append(name)
    if not chosen:
        raise UserError(
            f"none of the execution providers {', '.join(config.providers)} is available "
            f"(this onnxruntime has {', '.join(sorted(available))}): fix inference.providers"
        )
    names = [provider_name(p) for p in chosen]
    if precision == "fp16" and not set(names) & set(GPU_PROVIDERS):
        raise UserError(f"this bundle is fp16, for TensorRT or CUDA, and only {', '.join(names)} is available here "
                        "(fp16 runs slower than fp32 on CPU): export it with --precision int8 or fp32 for this machine")
    return chosen


def _check_io(session: ort.InferenceSession, spec, name: str, bundle: Path) -> None:
    """The graph's inputs must be the ones the manifest promises (names, dtypes, static dims)."""
    actual = {i.name: i for i in session.get_inputs()}
    for expected in spec.inputs:
        got = actual.get(expected["name"])
        if got is None:
            raise UserError(
                f"{bundle / spec.file} has no input {expected['name']!r} (it has {', '.join(actual)}): "
                "the manifest and graph disagree, re-export the bundle"
            )
        static_expected = [d for d in expected["shape"] if isinstance(d, int)]
        static_got = [d for d in got.shape if isinstance(d, int)]
        if static_expected != static_got:
            raise UserError(
                f"{name} input {got.name} has shape {got.shape} but the manifest says {expected['shape']}: "
                "re-export the bundle"
            )


def open_sessions(bundle: Path, manifest: Manifest, names: tuple[str, ...], config: InferenceConfig,
                  routing: dict[str, int8_kernels.Routing] | None = None) -> dict[str, ort.InferenceSession]:
    """One onnxruntime session per named graph, its IO checked against the manifest.

    A provider that silently fell back (CUDA or TensorRT libraries missing) is logged; one that
    refuses a graph outright (OpenVINO without a kernel for one of its operators) is dropped for
    that graph with a warning, and the rest of the list opens it. An int8 graph opened on
    onnxruntime's CPU provider gets the convolution kernel ``inference.int8_conv`` picks for this
    CPU (runtime/int8_kernels.py); ``routing``, where given, gets what was done to each graph.
    """
    providers = provider_list(config, manifest.precision)
    options = session_options(config)
    sessions = {}
    for name in names:
        spec = manifest.graphs[name]
        session = None
        for start in range(len(providers)):
            tried = providers[start:]
            source: str | bytes = str(bundle / spec.file)
            if manifest.precision == "int8" and name in ("encoder", "step") and provider_name(tried[0]) == CPU:
                # The zero-point trick is for onnxruntime's own kernels: TensorRT wants zero points of 0.
                source, routed = int8_kernels.session_source(bundle / spec.file, config.int8_conv,
                                                             config.int8_gemm_min_depth)
                if routed is not None and routing is not None:
                    routing[name] = routed
            try:
                session = ort.InferenceSession(source, options, providers=tried)
                break
            except Exception as exc:  # onnxruntime raises its own types for broken graphs
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                if len(tried) == 1:
                    raise UserError(f"onnxruntime cannot load {bundle / spec.file}: {reason}") from None
                log.warning("%s cannot be opened on %s (%s): trying %s", name, provider_name(tried[0]), reason,
                            provider_name(tried[1]))
        assert session is not None
        _check_io(session, spec, name, bundle)
        wanted = provider_name(tried[0])
        got = session.get_providers()
        if got[0] != wanted:
            log.warning("%s runs on %s, not %s: onnxruntime fell back (missing libraries?)", name, got[0], wanted)
        sessions[name] = session
    return sessions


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
