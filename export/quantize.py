"""int8 and fp16 encoders (and optionally heads), and the checks that decide whether they ship.

- CNN encoders (ResNet18): static QDQ, per-channel int8 weights, activations calibrated on real
  frames, then the int8 weights fine-tuned on the calibration frames (``export.finetune``) and,
  with ``quantization.weight_rounding=learned``, each weight's rounding chosen per convolution
  (``export.rounding``).
  Dynamic int8 would turn every convolution into ConvInteger, which is 4-12x slower than fp32 on
  x86 CPUs.
- Transformer encoders (DINOv2): dynamic int8 of the MatMul/Gemm weights (activations quantized
  per call); the patch-embedding convolution stays fp32 for the same reason.
- The head: fp32, unless ``quantization.head`` asks for dynamic int8 and it passes the checks.
- The fp32 fallback (int8, ``quantization.fallback_margin``): the bundle keeps the fp32 encoder and
  steps it instead where the int8 step's decision is a near tie, the decisions int8 flips.
- fp16: weights converted with the I/O kept as they are; only the GPU providers have fast fp16
  kernels, so it is for TensorRT and CUDA.

The checks compare the quantized bundle with fp32 onnxruntime on held-out real frames: the
encoder's feature cosine similarity, and per-head and all-three action agreement of the bundle as
it steps (its fallback included; the agreement of int8 alone and the fallback rate are reported).
"""

from __future__ import annotations

import contextlib
import io
import logging
import shutil
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from configs.errors import UserError
from export.calibration import Frames
from export.graphs import ENCODER_INPUT, HEAD_INPUTS
from export.sessions import check_session
from export.settings import DYNAMIC_ENCODERS, STATIC_ENCODERS
from runtime.manifest import FALLBACK_ENCODER_FILE
from runtime.policy import falls_back
from runtime.sessions import GPU_PROVIDERS

log = logging.getLogger(__name__)



def gpu_providers() -> list[str]:
    """The GPU execution providers this onnxruntime build has (fp16 needs one of them)."""
    return [p for p in GPU_PROVIDERS if p in ort.get_available_providers()]


class _Images:
    """onnxruntime's calibration reader: the encoder's input, ``batch`` images at a time, from the
    batches of the range ``set_range`` last chose (onnxruntime calibrates one range at a time)."""

    def __init__(self, images: np.ndarray, batch: int) -> None:
        self._all = [images[i:i + batch] for i in range(0, len(images), batch)]
        self.set_range(0, len(self._all))

    def __len__(self) -> int:
        return len(self._all)

    def set_range(self, start_index: int, end_index: int) -> None:
        self._batches = iter(self._all[start_index:end_index])

    def get_next(self) -> dict[str, np.ndarray] | None:
        batch = next(self._batches, None)
        return None if batch is None else {ENCODER_INPUT: batch}

    def rewind(self) -> None:  # onnxruntime calls it for some calibration methods
        pass


def even_batch(count: int, batch: int) -> int:
    """The largest batch size <= ``batch`` that splits ``count`` images evenly: onnxruntime's
    histogram calibrators (entropy, percentile) stack every batch's activations into one array and
    fail on a shorter last batch."""
    return max(size for size in range(1, min(batch, count) + 1) if count % size == 0)


def quantize_static_encoder(fp32: Path, out: Path, calibration: Frames, method: str, batch: int,
                            percentile: float = 99.999, chunk_images: int = 64) -> int:
    """Static QDQ int8 with per-channel weights, activation ranges from ``calibration``'s images; returns their count.

    onnxruntime keeps every intermediate activation of the images it calibrates on at once (about
    33 MB an image for ResNet18 at 224x224: 13.5 GB for 404 images). For minmax and percentile they
    are fed in ranges of about ``chunk_images`` images (about 1 GB): minmax ranges merge exactly;
    percentile's histogram of |activation| keeps the first range's bin width and grows by whole
    bins, so its thresholds land within a bin of one pass's (0.05% of a range at most, measured,
    docs/results/2026-12-20-chunked-percentile.md). entropy gets one pass.
    """
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    methods = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
               "percentile": CalibrationMethod.Percentile}
    prepared = out.with_name(out.stem + ".pre.onnx")
    images = calibration.images()
    if method != "minmax":  # the histogram calibrators stack a range's batches into one array
        batch = even_batch(len(images), batch)
    batches = -(-len(images) // batch)
    stride = batches if method == "entropy" else even_batch(batches, max(1, chunk_images // batch))
    try:
        # Folds constants and fuses what can be fused first, so QDQ pairs land where kernels fuse them.
        quant_pre_process(str(fp32), str(prepared), skip_symbolic_shape=True)
        # The histogram calibrators print a line per range to stdout, which is lm-export's report.
        with contextlib.redirect_stdout(io.StringIO()):
            quantize_static(str(prepared), str(out), _Images(images, batch),
                            quant_format=QuantFormat.QDQ, per_channel=True, activation_type=QuantType.QUInt8,
                            weight_type=QuantType.QInt8, calibrate_method=methods[method],
                            extra_options={"CalibPercentile": percentile, "CalibStridedMinMax": stride})
    finally:
        prepared.unlink(missing_ok=True)
        for stale in out.parent.glob("augmented_model*.onnx"):
            stale.unlink()
    return len(images)


def quantize_dynamic_matmuls(fp32: Path, out: Path) -> Path:
    """Dynamic int8 of the MatMul and Gemm weights; convolutions stay fp32 (ConvInteger is slow)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    quantize_dynamic(str(fp32), str(out), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])
    return out


def convert_fp16(fp32: Path, out: Path) -> Path:
    """fp16 weights and compute; inputs and outputs keep their types, so the manifest's contract holds."""
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    model = convert_float_to_float16(onnx.load(str(fp32)), keep_io_types=True, disable_shape_infer=False)
    onnx.save(model, str(out))
    return out


@dataclass
class PrecisionReport:
    """How a lower-precision bundle compares with fp32 onnxruntime on held-out real frames."""

    precision: str
    encoder_method: str
    head_precision: str
    samples: int
    calibration_images: int
    frames: str
    min_feature_cosine: float
    mean_feature_cosine: float
    head_agreement: dict[str, float]
    all_three_agreement: float
    median_abs_logit_diff: float
    min_feature_cosine_required: float
    min_agreement_required: float
    latency_ms: dict[str, float]
    provider: str
    note: str = ""
    finetune: str = ""
    # With quantization.fallback_margin: the agreement of the low-precision graphs alone, the
    # margin, and the share of held-out samples that stepped the fp32 encoder instead.
    alone_agreement: float | None = None
    fallback_margin: float = 0.0
    fallback_rate: float = 0.0
    # The gates beside the agreement (quantization.max_fallback_rate, min_speedup; reports from
    # before them carry neither and are judged as they were), and each way's p99 step beside
    # ``latency_ms``'s medians: fp32, the bundle as it steps, and with a fallback "<precision>_alone".
    max_fallback_rate_allowed: float = 1.0
    min_speedup_required: float = 0.0
    latency_p99_ms: dict[str, float] = field(default_factory=dict)
    # quantization.fp32_layers: the convolutions kept in fp32, and every convolution's cost alone.
    fp32_layers: list[str] = field(default_factory=list)
    layer_costs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def speedup(self) -> float | None:
        """fp32's median step over this bundle's, fallback included (None before it was timed)."""
        if self.precision not in self.latency_ms or "fp32" not in self.latency_ms:
            return None
        return self.latency_ms["fp32"] / max(self.latency_ms[self.precision], 1e-9)

    def _too_slow(self) -> bool:
        return bool(self.min_speedup_required) and self.speedup is not None and self.speedup < self.min_speedup_required

    def _falls_back_too_often(self) -> bool:
        return bool(self.fallback_margin) and self.fallback_rate > self.max_fallback_rate_allowed

    @property
    def passed(self) -> bool:
        return self.passed_but_speed() and not self._too_slow()

    def failure(self) -> str:
        problems = []
        if self.min_feature_cosine < self.min_feature_cosine_required:
            problems.append(f"feature cosine {self.min_feature_cosine:.4f} < {self.min_feature_cosine_required}")
        if self.all_three_agreement < self.min_agreement_required:
            problems.append(f"all-three action agreement {self.all_three_agreement:.1%} < "
                            f"{self.min_agreement_required:.0%} on {self.samples} held-out samples (median |logit "
                            f"change| {self.median_abs_logit_diff:.3f} at feature cosine {self.min_feature_cosine:.4f})")
        if self._falls_back_too_often():
            problems.append(f"the fp32 fallback ran on {self.fallback_rate:.1%} of {self.samples} held-out samples "
                            f"(margin {self.fallback_margin:g}), above quantization.max_fallback_rate "
                            f"{self.max_fallback_rate_allowed:.0%}: each such step is an int8 and an fp32 step, a second "
                            f"latency mode ({self.precision} alone agrees on {self.alone_agreement:.1%})")
        if self._too_slow():
            low = self.precision
            problems.append(f"its step, fallback included, takes {self.latency_ms[low]:.1f} ms (p99 "
                            f"{self.latency_p99_ms.get(low, float('nan')):.1f}) against the fp32 bundle's "
                            f"{self.latency_ms['fp32']:.1f} ms ({self.speedup:.2f}x, below quantization.min_speedup "
                            f"{self.min_speedup_required:g}x) on {self.provider}: the fp32 bundle is the faster one here")
        return "; ".join(problems)

    def remedy(self) -> str:
        """What a user can do about the checks that failed, one clause."""
        if self._too_slow() and self.passed_but_speed():
            return ("export fp32 (drop --precision), which is the faster bundle on this machine, or accept it knowingly "
                    "with --set quantization.min_speedup=0")
        hints = ["export fp32 (drop --precision)"]
        if self.calibration_images:  # a calibrated (static, ResNet18) encoder; dynamic int8 and fp16 only check
            hints.append("calibrate on frames closer to the robot's")
            hints.append("train the head on int8's own error (lm-train --int8-noise 4) and export it with "
                         "--set quantization.method=percentile --set quantization.finetune_epochs=0")
        if self._falls_back_too_often():
            hints.append(f"lower --set quantization.fallback_margin (now {self.fallback_margin:g}; fewer steps in fp32, "
                         "fewer near ties kept)")
            hints.append("or accept the fallback's share knowingly with --set quantization.max_fallback_rate=X")
        else:
            hints.append("or accept the disagreement knowingly with --set quantization.min_action_agreement=X "
                         "(checked in closed loop)")
        return ", ".join(hints)

    def passed_but_speed(self) -> bool:
        """Whether every check but the speed gate passed."""
        return (self.min_feature_cosine >= self.min_feature_cosine_required
                and self.all_three_agreement >= self.min_agreement_required and not self._falls_back_too_often())

    def latency_clause(self) -> str:
        """Each timed way's p50 / p99, e.g. "int8 24.1 / 27.0 ms, int8 alone 22.9 / 24.2 ms, fp32 31.0 / 33.9 ms"."""
        parts = []
        for key in (self.precision, f"{self.precision}_alone", "fp32"):
            if key in self.latency_ms:
                p99 = self.latency_p99_ms.get(key)
                parts.append(f"{key.replace('_', ' ')} {self.latency_ms[key]:.1f}"
                             + (f" / {p99:.1f}" if p99 is not None else "") + " ms")
        return ", ".join(parts)

    def summary(self) -> str:
        heads = ", ".join(f"{k} {v:.1%}" for k, v in self.head_agreement.items())
        speed = f"{self.speedup:.2f}x" if self.speedup is not None else "untimed"
        return (f"{self.precision} ({self.encoder_method} encoder, {self.head_precision} head) on {self.samples} held-out "
                f"samples: feature cosine min {self.min_feature_cosine:.4f}, agreement {heads}, all three "
                f"{self.all_three_agreement:.1%}{self.fallback_clause()}; step p50 / p99 {self.latency_clause()} "
                f"({speed} fp32's median, {self.provider})")

    def fallback_clause(self) -> str:
        """What the fp32 fallback did to the held-out samples (empty without one)."""
        if not self.fallback_margin:
            return ""
        return (f" (fp32 fallback below a margin of {self.fallback_margin:g} on {self.fallback_rate:.1%} of them; "
                f"{self.precision} alone {self.alone_agreement:.1%})")

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "passed": self.passed}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "PrecisionReport":
        """A report back from a manifest's ``quantization`` entry."""
        return cls(**{f.name: data[f.name] for f in fields(cls) if f.name in data})


def _cosines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a.reshape(len(a), -1).astype(np.float64), b.reshape(len(b), -1).astype(np.float64)
    return (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)


class SessionBundle:
    """An encoder and a head session stepping like the runtime: goal encoded once, tokens reshaped."""

    def __init__(self, encoder: ort.InferenceSession, head: ort.InferenceSession, token_shape: tuple[int, ...],
                 fallback: ort.InferenceSession | None = None, margin: float = 0.0) -> None:
        self.encoder, self.head, self.token_shape = encoder, head, token_shape
        self.fallback, self.margin = fallback, margin  # the fp32 encoder stepped on near ties

    def encode(self, views: np.ndarray) -> np.ndarray:
        return self.encoder.run(None, {ENCODER_INPUT: views})[0]

    def logits(self, current: np.ndarray, goal: np.ndarray) -> np.ndarray:
        shape = (1, *self.token_shape)
        return self.head.run(None, {HEAD_INPUTS[0]: current.reshape(shape), HEAD_INPUTS[1]: goal.reshape(shape)})[0][0]

    def step(self, views: np.ndarray, goal: np.ndarray, goal32: np.ndarray | None = None) -> np.ndarray:
        """One step's logits; with a fallback, the fp32 encoder's where this encoder's are a near tie."""
        logits = self.logits(self.encode(views), goal)
        if self.fallback is not None and falls_back(logits, self.margin):
            logits = self.logits(self.fallback.run(None, {ENCODER_INPUT: views})[0], goal32)
        return logits

    def goals(self, frames: Frames) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """Each sample's goal tokens (and its fp32 fallback's), encoded once as ``set_goal`` does."""
        return [(self.encode(goal), None if self.fallback is None else self.fallback.run(None, {ENCODER_INPUT: goal})[0])
                for goal in frames.goals]


def time_steps(bundles: dict[str, SessionBundle], frames: Frames, runs: int) -> dict[str, np.ndarray]:
    """Milliseconds of ``runs`` steps of each bundle, side by side: step k of every bundle in turn on
    sample k (cycling, each with its own goal), so a shared machine's drift moves them alike and a
    fallback runs on the samples whose decisions call for it."""
    goals = {name: bundle.goals(frames) for name, bundle in bundles.items()}
    times: dict[str, list[float]] = {name: [] for name in bundles}
    for k in range(-min(3, runs), runs):  # the first three are warm-up
        i = k % len(frames)
        for name, bundle in bundles.items():
            start = time.perf_counter()
            bundle.step(frames.views[i], *goals[name][i])
            if k >= 0:
                times[name].append((time.perf_counter() - start) * 1e3)
    return {name: np.asarray(values) for name, values in times.items()}


@dataclass
class Comparison:
    """Per-image feature cosines, per-sample per-head agreement (N, 3) and largest |logit diff| (N,)
    of the low-precision graphs alone; with a fallback, also the agreement of the fp32 encoder through
    the low-precision bundle's head (N, 3) and which samples fell back to it (N,)."""

    cosines: np.ndarray
    agree: np.ndarray
    logit_diff: np.ndarray
    fallback_agree: np.ndarray | None = None
    fell_back: np.ndarray | None = None

    @property
    def stepped_agree(self) -> np.ndarray:
        """Per-head agreement (N, 3) of the bundle as it steps: its fallback's where it fell back."""
        if self.fell_back is None:
            return self.agree
        return np.where(self.fell_back[:, None], self.fallback_agree, self.agree)


def compare(fp32: SessionBundle, low: SessionBundle, holdout: Frames) -> Comparison:
    """The low-precision bundle against fp32 on each held-out sample (its current and goal views)."""
    cosines, agree, diffs, fallback_agree, fell_back = [], [], [], [], []
    for views, goal in zip(holdout.views, holdout.goals):
        current32, goal32 = fp32.encode(views), fp32.encode(goal)
        current_low, goal_low = low.encode(views), low.encode(goal)
        cosines += [*_cosines(current32, current_low), *_cosines(goal32, goal_low)]
        logits32, logits_low = fp32.logits(current32, goal32), low.logits(current_low, goal_low)
        agree.append(logits32.argmax(-1) == logits_low.argmax(-1))
        diffs.append(float(np.abs(logits32 - logits_low).max()))
        if low.fallback is not None:
            fell_back.append(falls_back(logits_low, low.margin))
            fallback_agree.append(logits32.argmax(-1) == low.logits(current32, goal32).argmax(-1))
    if low.fallback is None:
        return Comparison(np.asarray(cosines), np.asarray(agree), np.asarray(diffs))
    return Comparison(np.asarray(cosines), np.asarray(agree), np.asarray(diffs), np.asarray(fallback_agree),
                      np.asarray(fell_back))


def make_report(precision: str, method: str, head_precision: str, calibration_images: int, holdout: Frames,
                result: Comparison, latency: dict[str, np.ndarray], provider: str, settings: Any,
                note: str = "", finetune: str = "", sensitivity: tuple[list[str], list[Any]] = ([], [])
                ) -> PrecisionReport:
    cosines, agree = result.cosines, result.stepped_agree
    fallback = {} if result.fell_back is None else {
        "alone_agreement": float(result.agree.all(axis=1).mean()), "fallback_margin": settings.fallback_margin,
        "fallback_rate": float(result.fell_back.mean())}
    return PrecisionReport(
        precision=precision, encoder_method=method, head_precision=head_precision, samples=len(holdout),
        calibration_images=calibration_images, frames=holdout.source,
        min_feature_cosine=float(cosines.min()), mean_feature_cosine=float(cosines.mean()),
        head_agreement={name: float(agree[:, i].mean()) for i, name in enumerate(("x", "y", "yaw"))},
        all_three_agreement=float(agree.all(axis=1).mean()), median_abs_logit_diff=float(np.median(result.logit_diff)),
        min_feature_cosine_required=settings.min_feature_cosine, min_agreement_required=settings.min_action_agreement,
        max_fallback_rate_allowed=settings.max_fallback_rate, min_speedup_required=settings.min_speedup,
        latency_ms={k: float(np.median(v)) for k, v in latency.items()},
        latency_p99_ms={k: float(np.percentile(v, 99)) for k, v in latency.items()},
        provider=provider, note=note, finetune=finetune, fp32_layers=list(sensitivity[0]),
        layer_costs=[cost.to_dict() for cost in sensitivity[1]], **fallback)


def lower_precision(precision: str, encoder_name: str, graphs: dict[str, Path], token_shape: tuple[int, ...],
                    frames: Frames, settings: Any, threads: int = 0, providers: list[str] | None = None,
                    policy: Any = None) -> tuple[dict[str, Path], PrecisionReport]:
    """Write the int8 or fp16 graphs beside the fp32 ones and check them; return the graphs to ship.

    ``settings`` is the export config's ``quantization`` section. The fp32 graphs are left in place;
    the caller swaps the returned ones in only when the report passed. ``policy`` (the PyTorch
    policy the graphs were exported from) is what a static-int8 encoder's fine-tuning trains
    through; without it the weights stay as rounded.
    """
    encoder32, head32 = graphs["encoder"], graphs["head"]
    calibration, holdout = frames.split(settings.holdout)
    providers = providers or ["CPUExecutionProvider"]
    out = {"encoder": encoder32.with_name(f"encoder.{precision}.onnx"), "head": head32}
    images = 0  # calibration images: static QDQ only
    finetune = ""
    if precision == "fp16":
        method = "fp16"
        convert_fp16(encoder32, out["encoder"])
        out["head"] = convert_fp16(head32, head32.with_name("head.fp16.onnx"))
    elif encoder_name in STATIC_ENCODERS:
        method = f"static QDQ per-channel ({settings.method} calibration)"
        images = quantize_static_encoder(encoder32, out["encoder"], calibration, settings.method, settings.batch,
                                         settings.percentile, settings.chunk_images)
        if settings.finetune_epochs and policy is not None:  # and then, where asked, the rounding learned
            from export.finetune import finetune_int8_encoder

            finetune = finetune_int8_encoder(out["encoder"], encoder32, policy, calibration, settings).summary()
            method += ", weights fine-tuned"
        elif settings.weight_rounding == "learned":
            from export.rounding import round_int8_encoder

            finetune = round_int8_encoder(out["encoder"], encoder32, calibration.images(), settings).summary()
        if settings.weight_rounding == "learned":
            method += ", rounding learned"
    elif encoder_name in DYNAMIC_ENCODERS:
        method = "dynamic int8 (MatMul/Gemm)"
        if settings.weight_rounding == "learned":  # nothing to learn: dynamic int8 has no calibrated graph
            method += ", weights rounded to nearest (weight_rounding=learned is for static int8)"
        quantize_dynamic_matmuls(encoder32, out["encoder"])
    else:
        raise UserError(f"--precision int8 quantizes the ResNet18 and DINOv2 encoders; a {encoder_name} bundle "
                        "is exported in fp32: drop --precision")

    reference = SessionBundle(check_session(encoder32, threads, providers), check_session(head32, threads, providers), token_shape)
    static_int8 = precision == "int8" and encoder_name in STATIC_ENCODERS
    sensitivity: tuple[list[str], list[Any]] = ([], [])
    if static_int8 and settings.fp32_layers:
        from export.sensitivity import keep_costliest_fp32, layer_costs

        # Measured on calibration samples: the held-out ones stay for the checks.
        subset = Frames(calibration.views[:settings.sensitivity_samples], calibration.goals[:settings.sensitivity_samples],
                        calibration.source)
        costs = layer_costs(out["encoder"], reference.encoder, reference.head, token_shape, subset, threads)
        sensitivity = (keep_costliest_fp32(out["encoder"], costs, settings.fp32_layers), costs)
        method += f", {len(sensitivity[0])} most sensitive convolutions in fp32"
    low_encoder = check_session(out["encoder"], threads, providers, int8=static_int8)
    provider = low_encoder.get_providers()[0]
    head_precision = "fp16" if precision == "fp16" else "fp32"
    fallback, margin = None, 0.0
    if precision == "int8" and settings.fallback_margin:
        # The bundle keeps the fp32 encoder for the steps whose int8 decision is a near tie.
        out["fallback_encoder"] = Path(shutil.copyfile(encoder32, encoder32.with_name(FALLBACK_ENCODER_FILE)))
        fallback, margin = reference.encoder, settings.fallback_margin
    low = SessionBundle(low_encoder, check_session(out["head"], threads, providers), token_shape, fallback, margin)
    result = compare(reference, low, holdout)
    note = ""
    if precision == "int8" and settings.head:
        # The int8 head is kept only if the bundle with it passes the same checks.
        int8_head = quantize_dynamic_matmuls(head32, head32.with_name("head.int8.onnx"))
        trial = SessionBundle(low_encoder, check_session(int8_head, threads, providers), token_shape, fallback, margin)
        trial_result = compare(reference, trial, holdout)
        trial_report = make_report(precision, method, "int8", images, holdout, trial_result, {}, provider, settings)
        if trial_report.passed:
            out["head"], low, result, head_precision = int8_head, trial, trial_result, "int8"
        else:
            note = f"head kept in fp32: with an int8 head, {trial_report.failure()}"
            int8_head.unlink()
    timed = {"fp32": reference, precision: low}
    if low.fallback is not None:  # and the same graphs without it: the step's other mode
        timed[f"{precision}_alone"] = SessionBundle(low.encoder, low.head, token_shape)
    latency = time_steps(timed, holdout, settings.latency_runs)
    report = make_report(precision, method, head_precision, images, holdout, result, latency, provider, settings, note,
                         finetune, sensitivity)
    return out, report
