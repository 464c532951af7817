"""The latency report of a run: per-stage percentiles, loop rate, misses, safety stops."""

from __future__ import annotations

import json
import math
import sys
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from runtime.loop import STAGES, EpisodeResult

LATENCY_KEYS = (*STAGES, "frame_age")


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None, "p99": None, "max": None}
    array = np.asarray(values, dtype=float)
    return {
        "p50": float(np.percentile(array, 50)),
        "p95": float(np.percentile(array, 95)),
        "p99": float(np.percentile(array, 99)),
        "max": float(array.max()),
    }


def max_rss_mb() -> float | None:
    """Peak resident memory of this process (MB): what the robot's computer must spare for the runtime."""
    try:
        import resource
    except ImportError:  # not on Windows
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1 << 20) if sys.platform == "darwin" else peak / 1024


def merge_results(results: list[EpisodeResult]) -> EpisodeResult:
    """One result for several episodes of a run: their steps, counts, time and stops added up; the
    outcome is "reached" when every episode reached, else the first one's that did not."""
    if len(results) == 1:
        return results[0]
    merged = EpisodeResult(outcome="reached" if results else "running")
    maxlen = results[0].steps.maxlen if results else None
    merged.steps = deque((s for r in results for s in r.steps), maxlen=maxlen)
    for result in results:
        merged.step_count += result.step_count
        merged.duration_s += result.duration_s
        merged.deadline_misses += result.deadline_misses
        for key, count in result.safety_stops.items():
            merged.safety_stops[key] = merged.safety_stops.get(key, 0) + count
        if merged.outcome == "reached" and result.outcome != "reached":
            merged.outcome, merged.reason = result.outcome, result.reason
    return merged


def loop_rate_hz(steps) -> float:
    """Steps per second over the kept steps, episode by episode (a step's index restarts at 0 with
    each episode, and the time between episodes is not the loop's)."""
    intervals, span, previous = 0, 0.0, None
    for step in steps:
        if previous is not None and step.index > previous.index:
            intervals += 1
            span += step.stamp_s - previous.stamp_s
        previous = step
    return intervals / span if span > 0 else 0.0


def build_report(result: EpisodeResult, model: str, providers: dict[str, str], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    steps = result.steps
    latency = {}
    for key in LATENCY_KEYS:
        if key == "frame_age":
            values = [s.frame_age_ms for s in steps if s.frame_age_ms is not None]
        else:
            values = [s.timings_ms[key] for s in steps if key in s.timings_ms]
        latency[key] = percentiles(values)
    loop_hz = loop_rate_hz(steps)  # over the kept steps
    overhead = [s.timings_ms["total"] - s.timings_ms["infer"] for s in steps if "infer" in s.timings_ms]
    report = {
        "steps": result.step_count,
        # the latency figures are over the newest kept steps (loop.keep_steps)
        "kept_steps": len(steps),
        "duration_s": result.duration_s,
        "loop_hz": loop_hz,
        # The rate the step's p95 would allow: what this bundle can hold on this machine.
        "holdable_hz": 1e3 / latency["total"]["p95"] if latency["total"]["p95"] else None,
        "outcome": result.outcome,
        "reason": result.reason,
        "latency_ms": latency,
        "loop_overhead_ms": percentiles(overhead),
        "deadline_misses": result.deadline_misses,
        "safety_stops": dict(sorted(result.safety_stops.items())),
        "provider": providers.get("encoder") or next(iter(providers.values()), ""),
        "providers": providers,
        "model": model,
        "max_rss_mb": max_rss_mb(),
    }
    report.update(extra or {})
    return report


def fallback_counts(policy: Any) -> dict[str, Any] | None:
    """How often an int8 bundle stepped its fp32 fallback (None where it has none open)."""
    if not policy.fallback_margin:
        return None
    return {"margin": policy.fallback_margin, "steps": policy.steps, "fallback_steps": policy.fallback_steps}


def format_report(report: dict[str, Any]) -> str:
    def cell(value: float | None) -> str:
        return "      -" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:7.1f}"

    lines = [
        f"{report['steps']} steps in {report['duration_s']:.1f} s ({report['loop_hz']:.2f} Hz), "
        f"outcome: {report['outcome']}" + (f" ({report['reason']})" if report["reason"] else ""),
        f"model {report['model']} on {report['provider']}",
        f"{'latency ms':<12}{'p50':>7}{'p95':>7}{'p99':>7}{'max':>7}",
    ]
    for key in LATENCY_KEYS:
        row = report["latency_ms"][key]
        lines.append(f"{key:<12}{cell(row['p50'])}{cell(row['p95'])}{cell(row['p99'])}{cell(row['max'])}")
    row = report["loop_overhead_ms"]
    lines.append(f"{'total-infer':<12}{cell(row['p50'])}{cell(row['p95'])}{cell(row['p99'])}{cell(row['max'])}")
    if report.get("holdable_hz"):
        lines.append(f"holdable rate: {report['holdable_hz']:.1f} Hz (p95 step)")
    if report.get("fallback"):
        fallback = report["fallback"]
        lines.append(f"int8 near ties (margin < {fallback['margin']:g}) stepped in fp32: {fallback['fallback_steps']} "
                     f"of {fallback['steps']} steps")
    if report.get("max_rss_mb"):
        lines.append(f"peak memory: {report['max_rss_mb']:.0f} MB RSS (this process: runtime, driver, bundle)")
    stops = ", ".join(f"{k} x{v}" for k, v in report["safety_stops"].items()) or "none"
    lines.append(f"deadline misses: {report['deadline_misses']}; safety stops: {stops}")
    return "\n".join(lines)


def write_report(report: dict[str, Any], path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(report, indent=2) + "\n")
