"""Shared fixtures: tiny, seeded policies so the suite stays fast on two cores; and the test tiers."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

# Small sizes that still exercise every code path: ResNet18 at 64x64 gives a 2x2 map per view,
# DINOv2 with two blocks at 28x42 gives 2x3 patches, gsam2-head pools to a 4x4 grid.
TINY = {
    "resnet18": {"image_size": (64, 64)},
    "dinov2-s": {"image_size": (28, 42), "dinov2_layers": 2},
    "gsam2-head": {"gsam2_grid": (4, 4)},
}


def tiny_config(encoder: str, attention: str = "uni", **extra):
    from policy import PolicyConfig

    return PolicyConfig(encoder=encoder, attention=attention, **{**TINY[encoder], **extra})


def tiny_policy(encoder: str, attention: str = "uni", seed: int = 0, **extra):
    import torch

    from policy import build_policy

    torch.manual_seed(seed)
    return build_policy(tiny_config(encoder, attention, **extra)).eval()


def example_inputs(policy, batch: int = 1, seed: int = 0):
    """Random inputs for ``policy.forward``: (current, goal), and the object boxes of a gsam2 head."""
    import torch

    generator = torch.Generator().manual_seed(seed)
    config = policy.config
    if config.encoder == "gsam2-head":
        shape = (batch, *config.token_shape)
    else:
        shape = (batch, len(config.views), 3, *config.image_size)
    views = (torch.rand(shape, generator=generator), torch.rand(shape, generator=generator))
    boxes = (torch.rand(batch, 5, generator=generator), torch.rand(batch, 5, generator=generator))
    return views + boxes if config.box_inputs else views


@pytest.fixture
def tiny():
    return tiny_policy


def _export_sources_digest() -> str:
    """What the tiny bundle depends on: the exporter's and the policy's code, the export settings and
    the versions of the tools; a change to any of them exports it anew."""
    from tests.cached import ROOT, sources_digest

    files = [*ROOT.glob("export/*.py"), *ROOT.glob("policy/*.py"), ROOT / "runtime/manifest.py",
             ROOT / "configs/export.yaml", Path(__file__)]
    return sources_digest(files, ("torch", "onnx", "onnxscript", "onnxruntime"))


@pytest.fixture(scope="session")
def tiny_bundle(request, tmp_path_factory):
    """A ResNet18-uni bundle at 64x64 with seeded random weights, exported once (half a minute on two
    cores) and kept in pytest's cache directory, keyed by what it is made of, for the next run and
    the other xdist workers (tests/cached.py); each session checks its copy."""
    from export.bundle import export_bundle
    from runtime.manifest import verify_bundle
    from tests.cached import kept_directory

    out = tmp_path_factory.mktemp("bundle") / "tiny-resnet18-uni"
    kept_directory(request.config, "tiny-bundle", _export_sources_digest(), out,
                   lambda path: export_bundle(tiny_policy("resnet18", "uni", seed=2), path))
    verify_bundle(out)
    return out


def tiny_sam2_config(side: int = 128):
    """A SAM2 a few MB large with the released model's structure: Hiera stages, FPN, 256-d embeddings."""
    from policy.small_models import sam2_config

    return sam2_config(side)


def write_tiny_bert_vocab(path):
    """A WordPiece vocab.txt with BERT's ids for [PAD] 0, [UNK] 100, [CLS] 101, [SEP] 102, '.' 1012, '?' 1029."""
    from policy.small_models import write_bert_vocab

    return write_bert_vocab(path)


def tiny_grounding_dino_config(side: int = 128):
    """Grounding DINO with the released structure (Swin, BERT, deformable encoder/decoder), under 1 M parameters."""
    from policy.small_models import grounding_dino_config

    return grounding_dino_config(side)


def write_tiny_clip_tokenizer(directory):
    """OWLv2's CLIP BPE tokenizer files; end-of-text is the highest id, the pad token "!" is 0."""
    from policy.small_models import write_clip_tokenizer

    return write_clip_tokenizer(directory)


def tiny_owlv2_config(side: int = 64, vocab_size: int = 600):
    """OWLv2 with the released structure (CLIP ViT image tower with patch boxes, CLIP text tower), ~60 k parameters."""
    from policy.small_models import owlv2_config

    return owlv2_config(vocab_size, side)


@pytest.fixture(scope="session")
def tiny_gsam2_bundle(tmp_path_factory):
    """A complete Grounded SAM2 bundle: tiny random Grounding DINO (96x128), SAM2 (128) and head."""
    import torch

    from export.cli import main as export_main
    from policy import save_checkpoint
    from policy.grounding_dino import load_grounding_dino
    from policy.sam2 import load_sam2

    root = tmp_path_factory.mktemp("gsam2")
    torch.manual_seed(0)  # each model seeded as tests/export/test_sam2.py and test_detector.py seed theirs:
    load_sam2(config=tiny_sam2_config()).save_pretrained(root / "sam2")  # the same graphs, exported once
    torch.manual_seed(0)
    load_grounding_dino(config=tiny_grounding_dino_config()).save_pretrained(root / "gdino")
    write_tiny_bert_vocab(root / "gdino" / "vocab.txt")
    checkpoint = save_checkpoint(tiny_policy("gsam2-head"), root / "head.pt")
    code = export_main([str(checkpoint), "-o", str(root / "bundle"), "--sam2-dir", str(root / "sam2"),
                        "--detector-dir", str(root / "gdino"), "--set", "grounding.detector_size=[96,128]",
                        "--set", "grounding.text_length=12", "-q"])
    assert code == 0
    return root / "bundle"


@pytest.fixture(scope="session")
def tiny_owlv2_dir(tmp_path_factory):
    """A saved tiny random OWLv2 (64x64 input, 16 patches) with its CLIP tokenizer files."""
    import torch

    from policy.owlv2 import load_owlv2

    directory = tmp_path_factory.mktemp("owlv2") / "owlv2"
    vocab_size = write_tiny_clip_tokenizer(directory)
    torch.manual_seed(0)
    load_owlv2(config=tiny_owlv2_config(vocab_size=vocab_size)).save_pretrained(directory)
    return directory


@pytest.fixture(scope="session")
def tiny_owlv2_bundle(tmp_path_factory, tiny_gsam2_bundle, tiny_owlv2_dir):
    """The Grounded SAM2 bundle with OWLv2 in place of Grounding DINO (same tiny SAM2 and head)."""
    from export.cli import main as export_main

    root = tiny_gsam2_bundle.parent
    code = export_main([str(root / "head.pt"), "-o", str(root / "owl_bundle"), "--sam2-dir", str(root / "sam2"),
                        "--detector", "owlv2", "--detector-dir", str(tiny_owlv2_dir), "-q"])
    assert code == 0
    return root / "owl_bundle"


def edited_copy(bundle, out):
    """A copy of ``bundle`` at ``out``, and the function that edits its manifest in place:
    ``change(manifest_dict)`` -> ``out``, for tests of damaged bundles."""
    import json
    import shutil

    shutil.copytree(bundle, out)

    def edit(change):
        path = out / "manifest.json"
        data = json.loads(path.read_text())
        change(data)
        path.write_text(json.dumps(data))
        return out

    return edit


@pytest.fixture(scope="session")
def tiny_teacher_bundle(tiny_gsam2_bundle):
    """A teacher bundle (lm-export --teacher) of the Grounded SAM2 bundle's tiny Grounding DINO and SAM2."""
    from export.cli import main as export_main

    root = tiny_gsam2_bundle.parent
    code = export_main(["--teacher", "--sam2-dir", str(root / "sam2"), "--detector-dir", str(root / "gdino"),
                        "-o", str(root / "teacher"), "--set", "grounding.detector_size=[96,128]",
                        "--set", "grounding.text_length=12", "-q"])
    assert code == 0
    return root / "teacher"


@pytest.fixture(scope="session")
def images_dir(tmp_path_factory):
    """48 camera-like 64x64 PNG frames: calibration data for int8 exports and lm-bench."""
    import cv2
    import numpy as np

    from tests.export.conftest import room_image

    rng = np.random.default_rng(0)
    out = tmp_path_factory.mktemp("frames")
    for index in range(48):
        cv2.imwrite(str(out / f"frame_{index:03d}.png"), room_image(rng)[:, :, ::-1])
    return out


@pytest.fixture(scope="session")
def resnet_checkpoint(tmp_path_factory):
    """A tiny seeded ResNet18-uni checkpoint on disk."""
    from policy import save_checkpoint

    return save_checkpoint(tiny_policy("resnet18", seed=3), tmp_path_factory.mktemp("ckpt") / "r18.pt")


# -- the two tiers ----------------------------------------------------------------------------
# `pytest -m "not slow"` is the fast tier (every module, within a minute on two cores, warm); CI
# runs everything. Slow: whole processes end to end, training, the fake Spot, and the tests that
# export large graphs, known by their directory, file or fixtures (a few more carry the mark).
SLOW_DIRECTORIES = ("e2e", "training", "spot")
SLOW_FILES = {"export/test_precision.py", "export/test_finetune.py", "export/test_rounding.py", "export/test_sam2.py",
              "export/test_detector.py", "export/test_owlv2.py"}
SLOW_FIXTURES = {"tiny_gsam2_bundle", "tiny_owlv2_bundle", "tiny_owlv2_dir", "tiny_teacher_bundle"}

# -- what runs together -----------------------------------------------------------------------
# Under xdist (--dist loadgroup) the tests that share something costly run on one worker, so it is
# made once and no worker idles on another's lock (tests/graph_cache.py) for the same graph: the
# users of a module-scoped fixture run together (of a parametrised one, per parameter), and these
# fixtures and modules form one group because they export the same Grounding DINO, SAM2 and OWLv2.
GROUNDED = "grounded-sam2"
GROUPED_FIXTURES = {"tiny_gsam2_bundle": GROUNDED, "tiny_owlv2_bundle": GROUNDED, "tiny_owlv2_dir": GROUNDED,
                    "tiny_teacher_bundle": GROUNDED}
GROUPED_FILES = {"export/test_detector.py": GROUNDED, "export/test_sam2.py": GROUNDED, "export/test_owlv2.py": GROUNDED}
# The tests that drive a robot in real time (a mock or fake Spot in a process, a loop at its rate,
# timing asserted) run one at a time, beside the other worker's tests rather than another robot's.
ROBOT_DIRECTORIES = ("e2e", "spot")
ROBOTS = "robots"


def xdist_group(item, path: str) -> str | None:
    """The group ``item`` runs in under xdist, or None: anywhere."""
    names = set(getattr(item, "fixturenames", ()))
    for name, group in GROUPED_FIXTURES.items():
        if name in names:
            return group
    if path in GROUPED_FILES:
        return GROUPED_FILES[path]
    definitions = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
    params = getattr(getattr(item, "callspec", None), "params", {})
    for name in sorted(names):
        defs = definitions.get(name)
        if defs and defs[-1].scope == "module":
            return f"{path}[{params[name]!r}]" if name in params else path
    if path.split("/")[0] in ROBOT_DIRECTORIES:
        return ROBOTS
    return None


def pytest_collection_modifyitems(config, items):
    paths = {item.nodeid: _relative(item) for item in items}
    for item in items:
        path = paths[item.nodeid]
        parts = path.split("/")
        slow_fixture = SLOW_FIXTURES & set(getattr(item, "fixturenames", ()))
        if parts[0] in SLOW_DIRECTORIES or path in SLOW_FILES or slow_fixture:
            item.add_marker(pytest.mark.slow)
        group = xdist_group(item, path)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    # The slow tests first (a stable sort: each tier keeps its order), so that no long test is the
    # last one left on a worker while the other idles; ahead of them the modules that export the
    # Grounding DINO and SAM2 graphs on their own, so that the bundle fixtures find them exported
    # and no single setup pays for all of them.
    items.sort(key=lambda item: (paths[item.nodeid] not in GROUPED_FILES, item.get_closest_marker("slow") is None))


def _relative(item) -> str:
    return "/".join(Path(str(item.fspath)).resolve().relative_to(Path(__file__).resolve().parent).parts)


# -- the workers ------------------------------------------------------------------------------
# `-n auto` (pyproject.toml): one xdist worker per core this process may use, at most
# MAX_WORKERS: every worker loads torch and its own tiny models, and the end-to-end tests' robots
# share the cores with them.
MAX_WORKERS = 4


def pytest_xdist_auto_num_workers(config):
    return max(1, min(len(os.sched_getaffinity(0)), MAX_WORKERS))


def worker_threads() -> int | None:
    """torch's threads in an xdist worker: its share of the cores (None outside xdist)."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    return max(1, len(os.sched_getaffinity(0)) // workers) if workers else None


# -- each graph exported once ------------------------------------------------------------------
# tests/graph_cache.py: torch.onnx.export memoised on disk. The controller (or the one process of a
# run without xdist) picks the folder and passes it to the xdist workers in the environment.
GRAPH_FOLDER = "LASTMETER_TEST_GRAPH_FOLDER"


def pytest_addoption(parser):
    parser.addoption("--graph-cache", choices=("disk", "off"), default="disk",
                     help="disk (default): each distinct graph exported once, kept for later runs "
                          "(tests/graph_cache.py); off: export every time")


def pytest_configure(config):
    if config.getoption("--graph-cache") == "off" or os.environ.get("PYTEST_XDIST_WORKER"):
        return
    from tests.graph_cache import prune

    cache = getattr(config, "cache", None)
    root = cache.mkdir("lastmeter-graphs") if cache is not None else Path(tempfile.mkdtemp(prefix="lastmeter-graphs-"))
    os.environ[GRAPH_FOLDER] = str(prune(root))


def pytest_collection_finish(session):
    """Wrap the exporter once the tests' imports have loaded torch (a run that never needs it never loads it)."""
    threads = worker_threads()
    if threads is not None and "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    folder = os.environ.get(GRAPH_FOLDER)
    if folder and "torch" in sys.modules and session.config.getoption("--graph-cache") != "off":
        from tests.graph_cache import install

        session.config.stash[GRAPH_CACHE] = install(Path(folder))


GRAPH_CACHE = pytest.StashKey()
GRAPH_COUNTS = pytest.StashKey()  # the controller's sum of its workers' counts


def graph_counts(config) -> dict:
    cache = config.stash.get(GRAPH_CACHE, None)
    own = {"exported": cache.misses, "reused": cache.hits, "unkeyed": list(cache.unkeyed)} if cache else None
    return config.stash.get(GRAPH_COUNTS, own) or {"exported": 0, "reused": 0, "unkeyed": []}


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):  # an xdist worker: its counts go back to the controller
        session.config.workeroutput["graph_cache"] = graph_counts(session.config)


def pytest_testnodedown(node, error):
    counts = getattr(node, "workeroutput", {}).get("graph_cache")
    if counts:
        total = node.config.stash.setdefault(GRAPH_COUNTS, {"exported": 0, "reused": 0, "unkeyed": []})
        total["exported"] += counts["exported"]
        total["reused"] += counts["reused"]
        total["unkeyed"] += counts["unkeyed"]


def pytest_terminal_summary(terminalreporter, config):
    counts = graph_counts(config)
    if counts["exported"] + counts["reused"] + len(counts["unkeyed"]):
        terminalreporter.write_line(f"graph cache: {counts['exported']} graphs exported, {counts['reused']} reused, "
                                    f"{len(counts['unkeyed'])} not keyable ({'; '.join(sorted(set(counts['unkeyed'])))})")


# -- floats as IEEE 754 has them ------------------------------------------------------------------
@pytest.fixture
def ieee_floats():
    """Put the calling thread's floating-point environment back to the default: an onnxruntime
    session with ``inference.denormals_as_zero`` leaves it flushing subnormals to zero, under which
    hypothesis's float strategies refuse to run (and -0.0 < 0 comes out true)."""
    import ctypes
    import ctypes.util

    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    libm.fesetenv(ctypes.c_void_p(-1))  # FE_DFL_ENV
    yield


@pytest.fixture
def no_driver(monkeypatch):
    """Fails the test if a tool makes a driver (starts the mock, reaches a robot): for bad inputs,
    which must be refused before that."""
    import drivers.factory

    def refuse(*args, **kwargs):
        raise AssertionError("a driver was made for a bad input")

    monkeypatch.setattr(drivers.factory, "make_driver", refuse)

