"""A small progress display for the slow steps of an export, on stderr."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TextIO


class Progress:
    """Prints ``[i] step ... done (1.2 s)`` lines; ``quiet`` silences it for library use."""

    def __init__(self, stream: TextIO | None = None, quiet: bool = False) -> None:
        self.index = 0
        self.stream = stream or sys.stderr
        self.quiet = quiet

    @contextmanager
    def step(self, title: str) -> Iterator[None]:
        self.index += 1
        start = time.perf_counter()
        self._write(f"[{self.index}] {title} ...")
        try:
            yield
        except BaseException:
            self._write(" failed\n")
            raise
        self._write(f" done ({time.perf_counter() - start:.1f} s)\n")

    def note(self, text: str) -> None:
        self._write(f"      {text}\n")

    def _write(self, text: str) -> None:
        if not self.quiet:
            self.stream.write(text)
            self.stream.flush()
