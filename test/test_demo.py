"""The main job runs in CI: the README's demo command, its printed summary checked.

The demo starts estimator_node, the recorder and replay_node as separate processes on real DDS
(loopback, this test's domain id) and checks its own promises (every sample paired, nothing
dropped, errors below stated bounds); this test reads what it printed and what it left behind.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from msg_tools.bag import bag_info

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


def test_demo_runs_end_to_end_and_its_checks_pass(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "msg_tools.demo", "--out", str(out), "--domain-id", os.environ["ROS_DOMAIN_ID"]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    print(result.stdout[-4000:], result.stderr[-2000:])
    assert result.returncode == 0, result.stderr
    text = result.stdout
    assert "checks: all passed" in text
    samples = re.search(r"samples in \(right, left\)\s+: (\d+), (\d+)", text)
    configurations = re.search(r"configurations out\s+: (\d+)", text)
    assert samples and configurations
    assert int(samples[1]) == int(samples[2]) == int(configurations[1]) == 1000
    assert re.search(r"paired / unpaired / late\s+: 1000 / 0 / 0", text)
    assert text.count("(1) ") == 2 and "(2) " in text and "(3) " in text
    # What it says it left behind is there and readable.
    info = bag_info(out / "recorded")
    counts = {t.name: t.message_count for t in info.topics}
    assert counts["/object/configuration"] == counts["/ground_truth/configuration"] == 1000
    assert (out / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    leftover = subprocess.run(["pgrep", "-f", f"out {out}|bag:={out}"], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", "the demo left processes running"
