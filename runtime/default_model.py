"""Where the built-in default bundle lives, and exporting it on first use.

The export needs torch, which the robot side never imports: it runs in a subprocess
(``python -m export.default_bundle``) and needs the ``[export]`` extra installed.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

from configs.errors import UserError
from runtime.manifest import MANIFEST_NAME

DEFAULT_NAME = "default-resnet18-uni-224"


def cache_dir() -> Path:
    base = os.environ.get("LASTMETER_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache"), "lastmeter"
    )
    return Path(base)


def default_bundle(log=print) -> Path:
    """The default bundle's directory, exported into the cache directory if it is not there."""
    path = cache_dir() / DEFAULT_NAME
    if (path / MANIFEST_NAME).is_file():
        return path
    if importlib.util.find_spec("torch") is None:
        raise UserError(
            "the built-in default model is exported on first use, which needs torch: "
            "pip install 'lastmeter[export]', or pass --model BUNDLE"
        )
    log(f"exporting the built-in default model (random, untrained ResNet18-uni, 224x224) into {path}: "
        "good for latency, not for navigation")
    path.parent.mkdir(parents=True, exist_ok=True)
    result = subprocess.run([sys.executable, "-m", "export.default_bundle", str(path)], stdout=sys.stderr)
    if result.returncode != 0 or not (path / MANIFEST_NAME).is_file():
        raise UserError(f"exporting the default model into {path} failed (exit {result.returncode}): see above")
    return path
