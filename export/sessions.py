"""The one way lm-export opens an onnxruntime session for its checks and timings.

Tuned as the runtime's (``runtime.sessions.session_options``: spinning off, sequential, and for a
static-int8 graph the convolution kernel the runtime picks for this CPU), so that what the checks
compare and time is what the robot runs.
"""

from __future__ import annotations

from pathlib import Path

import onnxruntime as ort

from runtime import int8_kernels
from runtime.sessions import CPU, session_options
from runtime.settings import InferenceConfig


def check_session(path: Path, threads: int = 0, providers: list[str] | None = None,
                  int8: bool = False) -> ort.InferenceSession:
    """A session of the graph at ``path`` on ``providers`` (the CPU provider by default) with ``threads``
    intra-op threads (0 = onnxruntime's choice); ``int8``: a static-int8 graph, routed to this CPU's kernel."""
    config = InferenceConfig(threads=threads)
    source: str | bytes = str(path)
    if int8:
        source, _ = int8_kernels.session_source(path, config.int8_conv, config.int8_gemm_min_depth,
                                                config.int8_saturation_guard)
    return ort.InferenceSession(source, session_options(config), providers=providers or [CPU])
