"""Shared fixtures: tiny, seeded policies so the suite stays fast on two cores; and the test tiers."""

from __future__ import annotations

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
    import hashlib
    from importlib.metadata import version

    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted([*root.glob("export/*.py"), *root.glob("policy/*.py"), root / "runtime/manifest.py",
                        root / "configs/export.yaml", Path(__file__)]):
        digest.update(path.read_bytes())
    for package in ("torch", "onnx", "onnxscript", "onnxruntime"):
        digest.update(version(package).encode())
    return digest.hexdigest()[:16]


@pytest.fixture(scope="session")
def tiny_bundle(request, tmp_path_factory):
    """A ResNet18-uni bundle at 64x64 with seeded random weights, exported once (half a minute on two
    cores) and kept in pytest's cache directory, keyed by what it is made of, for the next run."""
    import shutil

    from export.bundle import export_bundle
    from runtime.manifest import verify_bundle

    cache = getattr(request.config, "cache", None)
    out = tmp_path_factory.mktemp("bundle") / "tiny-resnet18-uni"
    kept = cache.mkdir("lastmeter-tiny-bundle") / _export_sources_digest() if cache is not None else None
    if kept is not None and (kept / "manifest.json").is_file():
        shutil.copytree(kept, out)
        verify_bundle(out)
        return out
    export_bundle(tiny_policy("resnet18", "uni", seed=2), out)
    if kept is not None:
        shutil.rmtree(kept.parent, ignore_errors=True)  # older digests
        shutil.copytree(out, kept)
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
    torch.manual_seed(0)
    load_sam2(config=tiny_sam2_config()).save_pretrained(root / "sam2")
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
# `pytest -m "not slow"` is the fast tier (every module, within two minutes on two cores); CI
# runs everything. Slow: whole processes end to end, training, the fake Spot, and the tests that
# export large graphs, known by their directory, file or fixtures (a few more carry the mark).
SLOW_DIRECTORIES = ("e2e", "training", "spot")
SLOW_FILES = {"export/test_precision.py", "export/test_finetune.py", "export/test_rounding.py", "export/test_sam2.py",
              "export/test_detector.py", "export/test_owlv2.py"}
SLOW_FIXTURES = {"tiny_gsam2_bundle", "tiny_owlv2_bundle", "tiny_owlv2_dir"}


def pytest_collection_modifyitems(config, items):
    root = Path(__file__).resolve().parent
    for item in items:
        parts = Path(str(item.fspath)).resolve().relative_to(root).parts
        slow_fixture = SLOW_FIXTURES & set(getattr(item, "fixturenames", ()))
        if parts[0] in SLOW_DIRECTORIES or "/".join(parts) in SLOW_FILES or slow_fixture:
            item.add_marker(pytest.mark.slow)
