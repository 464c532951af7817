"""What the suite makes once and keeps: a directory built per digest of the code that builds it, in
pytest's cache directory, for later runs and for the other xdist workers of this one.

A build happens under a lock (a second worker waits for it rather than building the same thing),
into a sibling that is renamed into place when complete, so no reader ever sees half of it.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Callable, Iterable

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def locked(path: Path):
    """Hold an exclusive lock on ``path`` (made if missing) across processes."""
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def sources_digest(files: Iterable[Path], packages: Iterable[str]) -> str:
    """A digest of ``files``' bytes and the installed versions of ``packages``."""
    digest = hashlib.sha256()
    for path in sorted(files):
        digest.update(str(path.relative_to(ROOT)).encode())
        digest.update(path.read_bytes())
    for package in packages:
        try:
            digest.update(f"{package}={version(package)}".encode())
        except PackageNotFoundError:
            digest.update(f"{package}=none".encode())
    return digest.hexdigest()[:16]


def kept_directory(config, name: str, digest: str, out: Path, build: Callable[[Path], object]) -> Path:
    """``out``, a copy of what ``build(path)`` makes at ``path``, built once per ``digest`` and kept in
    pytest's cache (``lastmeter-NAME/DIGEST``); other digests' copies are removed when a new one is
    built. Without pytest's cache, ``build(out)`` every time."""
    cache = getattr(config, "cache", None)
    if cache is None:
        build(out)
        return out
    folder = cache.mkdir(f"lastmeter-{name}")
    kept = folder / digest
    with locked(folder / ".lock"):
        if not kept.is_dir():
            for other in folder.iterdir():
                if other.is_dir():
                    shutil.rmtree(other, ignore_errors=True)
            staging = folder / f".{digest}.part"
            build(staging)
            os.replace(staging, kept)
    shutil.copytree(kept, out)
    return out
