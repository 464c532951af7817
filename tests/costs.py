"""Where the suite's time goes: a pytest plugin that splits each test's wall time into kinds of work.

``python -m pytest -p tests.costs --costs costs.json`` wraps the calls that cost the most
(``torch.onnx.export``, onnxruntime's quantization, the training loops, sessions and their runs,
MuJoCo's models and renderers, Zenoh sessions, subprocesses waited on, sleeps) and writes, per test,
the seconds spent in each, counted exclusively (an ONNX session made inside an export counts as
the session's, not twice). Only the main thread is counted; whatever is left is "other" (Python,
numpy, the tests' own work). Run it serially: it measures, it does not speed anything up.
"""

from __future__ import annotations

import functools
import json
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest

# (module, attribute path, kind): the calls timed. Modules that are not installed are skipped.
TIMED = (
    ("torch.onnx", "export", "export"),
    ("onnxruntime.quantization", "quantize_static", "quantize"),
    ("onnxruntime.quantization", "quantize_dynamic", "quantize"),
    ("policy.train", "train", "train"),
    ("training.recipe", "fit", "train"),
    ("training.segmenter", "fit_segmenter", "train"),
    ("onnxruntime", "InferenceSession.__init__", "ort_session"),
    ("onnxruntime", "InferenceSession.run", "ort_run"),
    ("sim.scene", "SceneRenderer.__init__", "mujoco"),
    ("sim.scene", "SceneRenderer.render", "mujoco"),
    ("zenoh", "open", "zenoh"),
    ("subprocess", "Popen.wait", "subprocess"),
    ("subprocess", "Popen.communicate", "subprocess"),
    ("time", "sleep", "sleep"),
)


class Ledger:
    """Exclusive time per kind for the test running now, on the main thread."""

    def __init__(self) -> None:
        self.tests: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
        self.current: str | None = None
        self._stack: list[list] = []  # [kind, started]

    def enter(self, kind: str) -> None:
        now = time.perf_counter()
        if self._stack:
            outer = self._stack[-1]
            self._charge(outer[0], now - outer[1])
        self._stack.append([kind, now])

    def leave(self) -> None:
        now = time.perf_counter()
        kind, started = self._stack.pop()
        self._charge(kind, now - started)
        if self._stack:
            self._stack[-1][1] = now

    def _charge(self, kind: str, seconds: float) -> None:
        if self.current is not None:
            self.tests[self.current][kind] += seconds


LEDGER = Ledger()
MAIN = threading.main_thread()


def _timed(function, kind: str):
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        if threading.current_thread() is not MAIN:
            return function(*args, **kwargs)
        LEDGER.enter(kind)
        try:
            return function(*args, **kwargs)
        finally:
            LEDGER.leave()

    return wrapper


EXPORTS: list[dict] = []


def _export_key(module, args) -> str:
    """What an export of ``module`` on ``args`` is made of: its class, weights and example shapes."""
    import hashlib

    digest = hashlib.sha256(type(module).__qualname__.encode())
    for name, tensor in module.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().contiguous().cpu().numpy().tobytes())
    for arg in args if isinstance(args, tuple) else (args,):
        digest.update(str(getattr(arg, "shape", arg)).encode())
    return digest.hexdigest()[:12]


def _logged_export(function):
    @functools.wraps(function)
    def wrapper(module, args=(), *rest, **kwargs):
        started = time.perf_counter()
        try:
            return function(module, args, *rest, **kwargs)
        finally:
            EXPORTS.append({"test": LEDGER.current, "graph": type(module).__name__, "key": _export_key(module, args),
                            "seconds": round(time.perf_counter() - started, 3)})

    return wrapper


def _install() -> None:
    import importlib

    import torch.onnx

    torch.onnx.export = _logged_export(torch.onnx.export)

    for module_name, path, kind in TIMED:
        try:
            owner = importlib.import_module(module_name)
        except ImportError:
            continue
        *parents, name = path.split(".")
        for parent in parents:
            owner = getattr(owner, parent)
        setattr(owner, name, _timed(getattr(owner, name), kind))


def pytest_addoption(parser):
    parser.addoption("--costs", metavar="FILE", help="write each test's time by kind of work to FILE (JSON)")


def pytest_collection_finish(session):
    if session.config.getoption("--costs"):
        _install()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    LEDGER.current = item.nodeid
    started = time.perf_counter()
    yield
    LEDGER.tests[item.nodeid]["wall"] += time.perf_counter() - started
    LEDGER.current = None


def pytest_sessionfinish(session):
    out = session.config.getoption("--costs")
    if not out:
        return
    rows = {}
    for nodeid, kinds in LEDGER.tests.items():
        counted = sum(v for k, v in kinds.items() if k != "wall")
        rows[nodeid] = {**{k: round(v, 3) for k, v in kinds.items()}, "other": round(kinds["wall"] - counted, 3)}
    Path(out).write_text(json.dumps({"tests": rows, "exports": EXPORTS}, indent=1, sort_keys=True))
