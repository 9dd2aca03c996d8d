"""Progress on long work: a bar on a terminal, nothing otherwise."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, enabled: bool | None = None, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._stage = ""
        self._start = time.perf_counter()

    def stage(self, name: str):
        self._stage = name
        self._start = time.perf_counter()
        self._draw(f"{name} ...")

    def update(self, done: int, total: int):
        width = 30
        filled = int(width * done / max(total, 1))
        self._draw(f"{self._stage:<10} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}")

    def done(self):
        if self.enabled:
            self.stream.write("\r\033[K")
            self.stream.flush()

    def _draw(self, text: str):
        if self.enabled:
            self.stream.write("\r\033[K" + text)
            self.stream.flush()


QUIET = Progress(enabled=False)
