"""Diagnostics by hand, in diagnostic_updater's conventions (diagnostic_updater is not on PyPI).

What we follow from diagnostic_updater (ROS 2 ``diagnostic_updater`` Python package):

* each task publishes one ``DiagnosticStatus`` named ``"<node name>: <task name>"``, with
  ``hardware_id``, a one-line ``message`` and key/value details (``DiagnosticStatusWrapper.add``);
* a task's level is the worst of what it found, and its message is the summary of that worst
  condition; several conditions at the same level are joined with ``"; "``
  (``DiagnosticStatusWrapper.mergeSummary``);
* the whole array is published on ``/diagnostics`` at least once a second (``Updater`` period);
* frequency is measured over a sliding window of events, as ``FrequencyStatus`` does, and a
  stamp's age as ``TimeStampStatus`` does (receipt time minus header stamp).
"""

from __future__ import annotations

import collections
from collections.abc import Iterable
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

__all__ = ["CLOCK_MISMATCH_S", "LEVEL_NAMES", "FrequencyWindow", "StatusBuilder", "clock_mismatch"]

#: A stamp this much (s) older than the node's clock on receipt comes from another clock: no
#: transport or backlog delays a tactile sample that long (the inputs' queue holds at most 1 s).
CLOCK_MISMATCH_S = 10.0

LEVEL_NAMES = {
    DiagnosticStatus.OK: "OK",
    DiagnosticStatus.WARN: "WARN",
    DiagnosticStatus.ERROR: "ERROR",
    DiagnosticStatus.STALE: "STALE",
}
_SEVERITY = {
    DiagnosticStatus.OK: 0,
    DiagnosticStatus.WARN: 1,
    DiagnosticStatus.ERROR: 2,
    DiagnosticStatus.STALE: 3,
}


def clock_mismatch(delays_s: Iterable[float], use_sim_time: bool) -> str | None:
    """What to say when the stamps are far behind the node's clock (a bag's stamps against the
    wall clock: the node needs ``use_sim_time``), or None when they are not."""
    finite = [d for d in delays_s if d == d]  # NaN: nothing received yet
    if not finite or max(finite) <= CLOCK_MISMATCH_S:
        return None
    delay = max(finite)
    if use_sim_time:
        return (
            f"stamps {delay:.3g} s behind /clock: the clock and the stamps come from different sources "
            "(is /clock published by the replay of the same bag?)"
        )
    return (
        f"stamps {delay:.3g} s behind the node's clock: they are from another clock (a recorded bag?); "
        "run this node with -p use_sim_time:=true and replay_node with -p publish_clock:=true"
    )


@dataclass
class StatusBuilder:
    """DiagnosticStatusWrapper's summary/merge/add, for one task."""

    name: str
    hardware_id: str = ""
    level: bytes = DiagnosticStatus.OK
    messages: list[str] = field(default_factory=list)
    values: list[KeyValue] = field(default_factory=list)

    def merge(self, level: bytes, message: str) -> None:
        """Raise the level to ``level`` if worse; keep the messages of the worst level only."""
        if _SEVERITY[level] > _SEVERITY[self.level]:
            self.level, self.messages = level, [message]
        elif level == self.level and (level != DiagnosticStatus.OK or not self.messages):
            self.messages.append(message)

    def add(self, key: str, value: object) -> None:
        """A key/value detail; floats with 6 significant digits."""
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        self.values.append(KeyValue(key=key, value=text))

    def add_all(self, items: Iterable[tuple[str, object]]) -> None:
        for key, value in items:
            self.add(key, value)

    def build(self) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=self.level,
            name=self.name,
            message="; ".join(self.messages) if self.messages else "OK",
            hardware_id=self.hardware_id,
            values=list(self.values),
        )


class FrequencyWindow:
    """Event rate over the last ``window`` ticks, as diagnostic_updater's FrequencyStatus measures it.

    Call :meth:`event` on every message and :meth:`tick` once per diagnostics period; the rate is
    (events in the window) / (time spanned by the window).
    """

    def __init__(self, window: int = 5) -> None:
        self._ticks: collections.deque[tuple[int, int]] = collections.deque(maxlen=window + 1)
        self._count = 0

    def event(self) -> None:
        self._count += 1

    def tick(self, now_ns: int) -> float:
        """Record a tick at ``now_ns`` and return the rate (Hz) over the window; 0 before two ticks."""
        self._ticks.append((now_ns, self._count))
        (t0, c0), (t1, c1) = self._ticks[0], self._ticks[-1]
        return (c1 - c0) / ((t1 - t0) * 1e-9) if t1 > t0 else 0.0
