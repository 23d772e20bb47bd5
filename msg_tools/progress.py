"""A one-line progress bar for long commands, shown only on a terminal.

``with TerminalProgress("writing") as progress: ... progress(done, total)`` redraws
``[#####         ]  35.0% writing`` on stderr at most ten times a second while stderr is a
terminal, and ends the line when the block ends; into a pipe or a file it writes nothing, so logs
and captured output stay clean.
"""

from __future__ import annotations

import sys
import time
from typing import Self, TextIO

__all__ = ["TerminalProgress"]

_WIDTH = 30
_PERIOD_S = 0.1


class TerminalProgress:
    """Callable ``(done, total)``: the progress bar of one task (see the module doc)."""

    def __init__(self, label: str, stream: TextIO | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty()
        self._drawn = False
        self._last = -1.0

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        now = time.monotonic()
        if done < total and now - self._last < _PERIOD_S:
            return
        self._last = now
        fraction = min(1.0, max(0.0, done / total))
        bar = "#" * int(_WIDTH * fraction)
        self.stream.write(f"\r[{bar:<{_WIDTH}}] {100 * fraction:5.1f}% {self.label}")
        self.stream.flush()
        self._drawn = True

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
