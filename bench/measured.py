"""Run a module as a program and leave its peak memory in a file: ``python -m bench.measured OUT MODULE ARGS...``.

The peak resident set of a child (``VmHWM`` of ``/proc/self/status``) is only readable by the child
itself; the ``ru_maxrss`` its parent gets from ``wait4`` is not the child's own, as Linux carries the
parent's high-water mark over the ``vfork``/``exec`` that starts it. So the benchmarks start the
program through this wrapper, which runs it with :func:`runpy.run_module` as ``__main__`` (as
``python -m MODULE`` would) and writes the peak, in KiB, to ``OUT`` when the process exits.
"""

from __future__ import annotations

import atexit
import runpy
import sys
from pathlib import Path

__all__ = ["main"]


def _peak_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return -1


def main() -> None:
    out, module, *args = sys.argv[1:]
    atexit.register(lambda: Path(out).write_text(str(_peak_kib())))
    sys.argv = [module, *args]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
