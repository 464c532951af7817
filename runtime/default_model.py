"""The built-in bundles, named ``builtin:NAME`` wherever a bundle directory is taken.

- ``builtin:object-centric`` (the default of ``lm-run --mock``): the trained object-centric head
  with its category segmenter, shipped in the package (``runtime/bundled/object-centric``), made
  by the recipes that its manifest's ``source`` records (docs/shipped-bundle.md). It loads with
  onnxruntime alone. Trained on the mock's four cameras: not a bundle for Spot's rig.
- ``builtin:resnet18-random``: a seeded, random, untrained ResNet18-uni at 224x224, for latency
  work only. Its export needs torch, which the robot side never imports: it runs once in a
  subprocess (``python -m export.default_bundle``, the ``[export]`` extra) into the cache
  directory.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

from configs.errors import UserError
from runtime.manifest import MANIFEST_NAME

PREFIX = "builtin:"
SHIPPED = "object-centric"
RANDOM_RESNET = "resnet18-random"
NAMES = (SHIPPED, RANDOM_RESNET)
#: The cache directory's name for the exported random ResNet18.
DEFAULT_NAME = "default-resnet18-uni-224"


def cache_dir() -> Path:
    base = os.environ.get("LASTMETER_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache"), "lastmeter"
    )
    return Path(base)


def shipped_bundle() -> Path:
    """The trained object-centric bundle shipped in the package."""
    path = Path(str(resources.files("runtime") / "bundled" / SHIPPED))
    if not (path / MANIFEST_NAME).is_file():
        raise UserError(f"the shipped bundle is missing from {path}: reinstall lastmeter, or pass --model BUNDLE")
    return path


def resolve_model(text: str | None, log=print) -> Path:
    """The bundle directory ``--model`` names: a path, ``builtin:NAME``, or None for the shipped one."""
    if text is None:
        return shipped_bundle()
    if not text.startswith(PREFIX):
        return Path(text)
    name = text[len(PREFIX):]
    if name == SHIPPED:
        return shipped_bundle()
    if name == RANDOM_RESNET:
        return random_resnet_bundle(log)
    raise UserError(f"no built-in bundle {text!r}: use {' or '.join(PREFIX + n for n in NAMES)}, or a bundle directory")


def random_resnet_bundle(log=print) -> Path:
    """The random ResNet18's directory, exported into the cache directory if it is not there."""
    path = cache_dir() / DEFAULT_NAME
    if (path / MANIFEST_NAME).is_file():
        return path
    if importlib.util.find_spec("torch") is None:
        raise UserError(
            f"{PREFIX}{RANDOM_RESNET} is exported on first use, which needs torch: "
            "pip install 'lastmeter[export]', or pass --model BUNDLE"
        )
    log(f"exporting {PREFIX}{RANDOM_RESNET} (random, untrained ResNet18-uni, 224x224) into {path}: "
        "good for latency, not for navigation")
    path.parent.mkdir(parents=True, exist_ok=True)
    result = subprocess.run([sys.executable, "-m", "export.default_bundle", str(path)], stdout=sys.stderr)
    if result.returncode != 0 or not (path / MANIFEST_NAME).is_file():
        raise UserError(f"exporting {PREFIX}{RANDOM_RESNET} into {path} failed (exit {result.returncode}): see above")
    return path
