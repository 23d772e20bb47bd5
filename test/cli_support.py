"""Shared machinery of the tests that run the user's commands (this module holds no tests).

:func:`run` runs ``python -m <module> ARGS`` -- ``msg_tools`` by default -- as a user would from a
shell, with this test process's DDS domain, and returns what it printed and its exit status;
:func:`one_error_line` checks that a refusal is exactly one line, no traceback. The small bags
every test reads are synthesised once per session (:func:`small_bag`).
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path
from typing import Any

from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.offline.synth import Scenario, write_bag
from ros_harness import ROOT, node_env

__all__ = ["CLI", "CONFIG", "digest", "one_error_line", "renamed", "run", "run_here", "small_bag"]

CLI = "msg_tools.cli"
CONFIG = estimator_config(default_values())


def run(
    *args: str | Path,
    module: str = CLI,
    cwd: Path = ROOT,
    env: dict[str, str] | None = None,
    timeout_s: float = 120.0,
) -> subprocess.CompletedProcess:
    """``python -m module ARGS`` to its end; stdout and stderr captured as text."""
    return subprocess.run(
        [sys.executable, "-m", module, *map(str, args)],
        env=env if env is not None else node_env(),
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def run_here(capsys: Any, *args: str | Path) -> subprocess.CompletedProcess:
    """``msg_tools ARGS`` in this process (:func:`msg_tools.cli.main`; capsys captures its output):
    for the many variants of a case whose real command :func:`run` already covers."""
    from msg_tools.cli import main

    try:
        status = main([str(a) for a in args])
    except SystemExit as exc:  # argparse's usage errors
        status = int(exc.code or 0)
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), status, captured.out, captured.err)


def one_error_line(result: subprocess.CompletedProcess, status: int, *expected: str, prefix: str = "") -> str:
    """Assert a refusal: exit ``status``, nothing on stdout, one line on stderr holding every
    ``expected`` text (and starting with ``prefix``), no traceback. Returns the line.

    A usage error (status 2 of argparse) may be preceded by the usage lines argparse prints.
    """
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    if status == 2 and lines and lines[0].startswith("usage:"):
        lines = [line for line in lines if not line.startswith(("usage:", " "))]
    assert result.returncode == status, (result.returncode, result.stdout[-2000:], result.stderr[-2000:])
    assert "Traceback" not in result.stderr, result.stderr
    assert len(lines) == 1, lines
    assert lines[0].startswith(prefix), lines
    for text in expected:
        assert text in lines[0], (text, lines[0])
    return lines[0]


def digest(path: Path) -> dict[str, str]:
    """sha256 of every file below ``path`` (a bag's contents), by relative name."""
    if path.is_file():
        return {path.name: hashlib.sha256(path.read_bytes()).hexdigest()}
    files = sorted(p for p in path.rglob("*") if p.is_file())
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def small_bag(directory: Path, name: str = "bag", **scenario: object) -> Path:
    """A synthesised bag of the paper's scenario, 0.5 s at 100 Hz unless ``scenario`` says otherwise."""
    path = directory / name
    write_bag(path, Scenario(**({"duration_s": 0.5, "rate_hz": 100.0} | scenario)), CONFIG)
    return path


def renamed(source: Path, target: Path, names: dict[str, str]) -> Path:
    """A copy of the bag ``source`` with topics renamed (``names``: old -> new), the bytes unchanged."""
    from msg_tools.bag import BagReader, BagWriter

    with BagReader(source) as reader, BagWriter(target) as writer:
        for topic in reader.info.topics:
            writer.add_topic(names.get(topic.name, topic.name), topic.type)
        for raw in reader.messages():
            writer.write_raw(names.get(raw.topic, raw.topic), raw.data, raw.log_time_ns, raw.publish_time_ns)
    return target
