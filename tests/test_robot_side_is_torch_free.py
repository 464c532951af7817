"""The robot installs ``lastmeter`` without torch: importing the robot side (and the simulation,
which runs bundles through it) must leave torch unloaded. The import rules themselves are checked
from the source in tests/test_layering.py; this imports every module for real."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FORBIDDEN = {"torch", "torchvision", "transformers"}


def test_importing_every_robot_side_module_leaves_torch_unloaded():
    modules = sorted(
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        for package in ("runtime", "drivers", "configs", "sim")
        for p in (ROOT / package).rglob("*.py")
    )
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"bad = [m for m in {sorted(FORBIDDEN)!r} if m in sys.modules]\n"
        "print(bad); sys.exit(1 if bad else 0)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
