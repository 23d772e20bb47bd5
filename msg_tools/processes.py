"""Running ROS processes from Python: their environment, a clean stop, a group of them with logs.

What a launch file would do, for the tools, benchmarks and tests that start nodes as separate
processes: :func:`ros_env` confines DDS to loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)
and, when given, to one ``ROS_DOMAIN_ID``; :func:`stop_process` ends a node as Ctrl-C does
(SIGINT: rclpy shuts down cleanly) and kills it only if it hangs; :class:`ProcessGroup` starts
children in their own sessions, each logging to a file, and stops every one of them on success,
failure, Ctrl-C and SIGTERM.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import FrameType, TracebackType
from typing import Self

__all__ = ["ProcessGroup", "ros_env", "stop_process"]


def ros_env(domain_id: int | None = None, python_path: Iterable[str | os.PathLike[str]] = ()) -> dict[str, str]:
    """The environment of a child process: this one's, DDS on loopback, unbuffered, uncoloured logs.

    Args:
        domain_id: the child's ``ROS_DOMAIN_ID`` (None: inherited).
        python_path: directories put first on ``PYTHONPATH`` (e.g. the source tree the parent runs).
    """
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    paths = [str(p) for p in python_path]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(p for p in (*paths, env.get("PYTHONPATH", "")) if p))
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


def stop_process(process: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """SIGINT the process (a ROS node shuts down cleanly), SIGKILL it if stuck; its exit code."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def _interrupt(_signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt


class ProcessGroup:
    """Python children started in their own sessions, each logging to ``<log_dir>/<name>.log``.

    As a context manager, SIGTERM raises KeyboardInterrupt in the parent meanwhile, and every child
    still running is stopped (:func:`stop_process`) at the end, however the block ends.
    """

    def __init__(self, env: dict[str, str], log_dir: Path, cwd: Path | None = None) -> None:
        self.env, self.log_dir, self.cwd = env, log_dir, cwd
        self.children: dict[str, tuple[subprocess.Popen, object]] = {}
        self._previous_sigterm: object = None

    def start(self, name: str, args: Sequence[str]) -> subprocess.Popen:
        """Run ``python <args>`` (e.g. ``-m package.module ...``) as child ``name``."""
        log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 -- closed in stop()
        process = subprocess.Popen(
            [sys.executable, *args],
            env=self.env,
            cwd=self.cwd,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.children[name] = (process, log)
        return process

    def stop(self, name: str, timeout_s: float = 10.0) -> int:
        """Stop child ``name`` (SIGINT, then SIGKILL if it hangs); its exit code."""
        process, log = self.children.pop(name)
        try:
            return stop_process(process, timeout_s)
        finally:
            log.close()  # type: ignore[attr-defined]

    def stop_all(self) -> None:
        for name in list(self.children):
            self.stop(name)

    def __enter__(self) -> Self:
        self._previous_sigterm = signal.signal(signal.SIGTERM, _interrupt)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            self.stop_all()
        finally:
            signal.signal(signal.SIGTERM, self._previous_sigterm)  # type: ignore[arg-type]
