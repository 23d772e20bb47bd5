"""Shared helpers of the benchmarks: child-process environment, /proc readings, tables.

Every benchmark that starts rclpy in a child process confines it to loopback DDS and to one
domain id (:func:`child_env`, :func:`msg_tools.processes.ros_env`); CPU time and peak memory come
from ``/proc`` (no psutil).
"""

from __future__ import annotations

import cProfile
import os
import pstats
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from msg_tools.processes import ros_env

__all__ = [
    "OUT_DIR",
    "ROOT",
    "child_env",
    "cpu_seconds",
    "domain_id",
    "format_table",
    "peak_rss_mb",
    "per_second",
    "percentiles",
    "print_table",
    "process_cpu_s",
    "stage_times",
]

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "out" / "bench"
_DEFAULT_DOMAINS = range(60, 70)  # the benchmarks' own domain ids, unless ROS_DOMAIN_ID is set
_CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def domain_id() -> int:
    """``ROS_DOMAIN_ID`` from the environment, else one of 60-69 chosen by process id."""
    value = os.environ.get("ROS_DOMAIN_ID")
    if value:
        return int(value)
    return _DEFAULT_DOMAINS[os.getpid() % len(_DEFAULT_DOMAINS)]


def child_env(domain: int) -> dict[str, str]:
    """The environment of a child process: loopback DDS, ``domain``, this repository importable."""
    return ros_env(domain, [ROOT])


def process_cpu_s(pid: int | str = "self") -> float:
    """CPU time (s) of every thread of a process so far, in nanoseconds' resolution: the sum of
    ``/proc/<pid>/task/*/schedstat`` (time on CPU); :func:`cpu_seconds` (clock ticks) where the
    kernel has no schedstat. Threads that ended are not counted (a node's threads live as long as it)."""
    total_ns, found = 0, False
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return cpu_seconds(pid)
    for task in tasks:
        try:
            total_ns += int(Path(f"/proc/{pid}/task/{task}/schedstat").read_text().split()[0])
            found = True
        except (OSError, ValueError, IndexError):
            continue
    return total_ns * 1e-9 if found else cpu_seconds(pid)


def cpu_seconds(pid: int | str = "self") -> float:
    """User + system CPU time (s) of a process so far, from ``/proc/<pid>/stat`` (utime + stime)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()  # the command name may contain spaces
    return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS


def peak_rss_mb(pid: int | str = "self") -> float:
    """Peak resident set size (MiB) of a process: ``VmHWM`` of ``/proc/<pid>/status``."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmHWM in /proc/{pid}/status")


def per_second(fn: Callable[[], int], repeats: int = 3) -> float:
    """Best rate (items/s) over ``repeats`` runs of fn, which returns how many items it processed."""
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        count = fn()
        best = max(best, count / (time.perf_counter() - start))
    return best


def percentiles(values: Sequence[float], points: Sequence[float]) -> list[float]:
    """The given percentiles (0-100) of ``values``; NaN for each when there are none."""
    if len(values) == 0:
        return [float("nan")] * len(points)
    return [float(v) for v in np.percentile(np.asarray(values, dtype=float), points)]


def format_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A plain-text table: first column left-aligned, the others right-aligned."""
    cells = [[str(h) for h in headers], *[[str(c) for c in row] for row in rows]]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]

    def line(row: Sequence[str]) -> str:
        parts = [row[0].ljust(widths[0]), *(c.rjust(w) for c, w in zip(row[1:], widths[1:], strict=True))]
        return "  ".join(parts).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(cells[0]), rule, *(line(row) for row in cells[1:])])


def print_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    """Print :func:`format_table` and flush (the benchmarks' output is read as it comes)."""
    print(format_table(headers, rows))
    sys.stdout.flush()


def stage_times(
    profiler: cProfile.Profile, stage_of: Callable[[tuple[str, int, str]], str | None], other: str
) -> tuple[float, list[tuple[str, float]]]:
    """A profile's own time grouped by stage: (total s, [(stage, s)] largest first).

    ``stage_of(func)`` names the stage of a profiled function ``(file, line, name)``, or None for
    one that does work on behalf of its callers (builtins, the Python runtime): its time is passed
    on to its callers in proportion to the time each caller's calls took, recursively (memoised);
    what reaches no staged caller (cycles, the top level) goes to ``other``.
    """
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
    memo: dict[tuple, dict[str, float]] = {}
    active: set[tuple] = set()

    def owners(func: tuple) -> dict[str, float]:
        if func in memo:
            return memo[func]
        stage = stage_of(func)
        if stage is not None:
            memo[func] = {stage: 1.0}
            return memo[func]
        callers = stats[func][4] if func in stats else {}
        weights = {c: v[2] for c, v in callers.items() if c not in active}
        total = sum(weights.values())
        out: dict[str, float] = {}
        active.add(func)
        for caller, weight in weights.items() if total > 0.0 else ():
            for owner, share in owners(caller).items():
                out[owner] = out.get(owner, 0.0) + share * weight / total
        active.discard(func)
        memo[func] = out or {other: 1.0}
        return memo[func]

    totals: dict[str, float] = {}
    for func, entry in stats.items():
        for owner, share in owners(func).items():
            totals[owner] = totals.get(owner, 0.0) + entry[2] * share
    return sum(totals.values()), sorted(totals.items(), key=lambda kv: -kv[1])
