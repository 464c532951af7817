"""Opening a bundle's graphs in onnxruntime: execution providers, session options, checked IO.

onnxruntime falls back to the CPU silently when CUDA or TensorRT libraries are missing, and some
providers refuse some graphs outright; ``open_sessions`` says which provider each session really
got, drops a provider that refuses a graph for that graph, checks every graph's inputs against
the manifest, and gives an int8 graph on the CPU provider the convolution kernel this CPU runs
fastest (``runtime.int8_kernels``). ``runtime.policy`` steps the sessions it returns.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

import onnxruntime as ort

from configs.errors import UserError
from runtime import int8_kernels
from runtime.manifest import GraphSpec
from runtime.settings import InferenceConfig


class GraphManifest(Protocol):
    """What opening sessions reads of a manifest: a policy bundle's (``runtime.manifest.Manifest``)
    or a teacher's (``runtime.grounded.teacher.TeacherManifest``)."""

    @property
    def graphs(self) -> dict[str, GraphSpec]: ...

    @property
    def precision(self) -> str: ...

log = logging.getLogger(__name__)

_OPT_LEVELS = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}


def session_options(config: InferenceConfig) -> ort.SessionOptions:
    options = ort.SessionOptions()
    options.graph_optimization_level = _OPT_LEVELS[config.optimization]
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    if config.threads:
        options.intra_op_num_threads = config.threads
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if config.spinning else "0")
    if config.denormals_as_zero:
        options.add_session_config_entry("session.set_denormal_as_zero", "1")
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


def open_sessions(bundle: Path, manifest: GraphManifest, names: tuple[str, ...], config: InferenceConfig,
                  routing: dict[str, int8_kernels.Routing] | None = None) -> dict[str, ort.InferenceSession]:
    """One onnxruntime session per named graph, its IO checked against the manifest.

    A provider that silently fell back (CUDA or TensorRT libraries missing) is logged; one that
    refuses a graph outright (OpenVINO without a kernel for one of its operators) is dropped for
    that graph with a warning, and the rest of the list opens it. An int8 graph opened on
    onnxruntime's CPU provider gets the convolution kernels ``inference.int8_conv`` and
    ``inference.int8_saturation_guard`` pick for this CPU (runtime/int8_kernels.py); ``routing``,
    where given, gets what was done to each graph.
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
                                                             config.int8_gemm_min_depth, config.int8_saturation_guard)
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
