"""A one-line progress display on a terminal: phase, percentage, rate and time left.

``msg_tools estimate`` reports ``(phase, done, total)`` as it goes (see
:data:`kinematic_estimator.offline.estimate.Progress`): the tactile messages read, the smoother's
passes (``--offline``), the estimates written. :class:`TerminalProgress` redraws one line on a
terminal at most ten times a second and stays silent on a pipe or a file, so that logs and
scripts see only the results.
"""

from __future__ import annotations

import functools
import time
from typing import TextIO

__all__ = ["PHASE_NAMES", "TerminalProgress", "shared_terminal_progress"]

#: What each phase is called on the line, and the unit of its rate.
PHASE_NAMES = {
    "read": ("reading", "msg/s"),
    "tune": ("tuning", "contacts/s"),
    "smooth": ("smoothing", "samples/s"),
    "write": ("writing", "estimates/s"),
    "bags": ("bags", "msg/s"),
}
_REDRAW_S = 0.1


def _clock(seconds: float) -> str:
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class TerminalProgress:
    """``progress(phase, done, total)`` drawn on ``stream`` when it is a terminal.

    The rate is the phase's own (since its first report), the time left is that rate applied to
    what remains of the phase. :meth:`close` ends the line.
    """

    def __init__(self, stream: TextIO, clock=time.monotonic) -> None:
        self._stream = stream
        self._clock = clock
        self._live = bool(getattr(stream, "isatty", lambda: False)())
        self._phase: str | None = None
        self._started = 0.0
        self._first_done = 0
        self._drawn = -1.0
        self._width = 0

    def __call__(self, phase: str, done: int, total: int) -> None:
        if not self._live:
            return
        now = self._clock()
        if phase != self._phase:
            self._phase, self._started, self._first_done = phase, now, done
        elif now - self._drawn < _REDRAW_S and done < total:
            return
        self._drawn = now
        self._draw(self.line(phase, done, total, now - self._started, done - self._first_done))

    @staticmethod
    def line(phase: str, done: int, total: int, elapsed_s: float, done_in_phase: int) -> str:
        """The text shown for a report (``elapsed_s``: time in the phase, ``done_in_phase``: done in it)."""
        name, unit = PHASE_NAMES.get(phase, (phase, "/s"))
        fraction = min(1.0, done / total) if total > 0 else 0.0
        bar = "#" * int(30 * fraction)
        text = f"{name:>9} [{bar:<30}] {100 * fraction:5.1f}%"
        if elapsed_s > 0 and done_in_phase > 0:
            rate = done_in_phase / elapsed_s
            text += f"  {rate:,.0f} {unit}"
            if total > done:
                text += f"  {_clock((total - done) / rate)} left"
        return text

    def _draw(self, text: str) -> None:
        self._stream.write("\r" + text.ljust(self._width))
        self._stream.flush()
        self._width = len(text)

    def close(self) -> None:
        """End the line (if anything was drawn)."""
        if self._live and self._width:
            self._stream.write("\n")
            self._stream.flush()
            self._width = 0


@functools.cache
def shared_terminal_progress(stream: TextIO) -> TerminalProgress:
    """One :class:`TerminalProgress` per stream (the module-level ``terminal_progress`` draws on it)."""
    return TerminalProgress(stream)
