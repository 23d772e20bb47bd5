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

from kinematic_estimator.interface import CONFIGURATION_TOPIC, GROUND_TRUTH_TOPICS, PASSIVE_JOINT_TOPIC, absolute
from msg_tools.bag import bag_info

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


def test_demo_runs_end_to_end_and_its_checks_pass(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "kinematic_estimator.offline.demo",
            "--out",
            str(out),
            "--domain-id",
            os.environ["ROS_DOMAIN_ID"],
        ],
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
    assert counts[absolute(CONFIGURATION_TOPIC)] == counts[GROUND_TRUTH_TOPICS[0]] == 1000
    assert (out / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    leftover = subprocess.run(["pgrep", "-f", f"out {out}|bag:={out}"], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", "the demo left processes running"


def _by_stamp(bag: Path, topic: str) -> dict[int, object]:
    from kinematic_estimator.conversions import stamp_to_ns
    from msg_tools.bag import BagReader

    with BagReader(bag, topics=[topic]) as reader:
        return {stamp_to_ns(msg.header.stamp): msg for _raw, msg in reader.decoded()}


def test_live_outputs_agree_with_offline_estimate(tmp_path: Path) -> None:
    """synth -> replay_node -> estimator_node -> record (the demo's processes, over DDS), compared with
    ``msg_tools estimate`` on the same input bag: the same messages with the same values."""
    import numpy as np

    from kinematic_estimator.core.config import estimator_config
    from kinematic_estimator.offline.estimate import estimate_bag
    from kinematic_estimator.parameter_file import load_parameter_file

    out = tmp_path / "demo"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "kinematic_estimator.offline.demo",
            "--out",
            str(out),
            "--rate",
            "2.0",
            "--domain-id",
            os.environ["ROS_DOMAIN_ID"],
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    config = estimator_config(load_parameter_file(ROOT / "config" / "estimator.yaml"))
    estimate_bag(out / "input", tmp_path / "offline", config)
    for topic in (absolute(CONFIGURATION_TOPIC), absolute(PASSIVE_JOINT_TOPIC)):
        live, offline = _by_stamp(out / "recorded", topic), _by_stamp(tmp_path / "offline", topic)
        assert sorted(live) == sorted(offline) and len(live) == 1000, topic
        for stamp, msg in live.items():
            a, b = msg.points[0], offline[stamp].points[0]
            if topic.endswith("configuration"):
                for field in ("positions", "velocities", "accelerations"):
                    np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=1e-9, atol=1e-12)
            else:
                ta, tb = a.transforms[0].translation, b.transforms[0].translation
                np.testing.assert_allclose([ta.x, ta.y], [tb.x, tb.y], rtol=1e-9, atol=1e-12)
                assert len(a.velocities) == len(b.velocities)


def test_demo_never_replaces_a_folder_it_did_not_write(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from kinematic_estimator.offline.demo import main

    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "thesis.tex").write_text("months of work")
    assert main(["--out", str(mine)]) == 2
    assert (mine / "thesis.tex").read_text() == "months of work"
    assert "not replacing it" in capsys.readouterr().err


def test_demo_out_is_relative_to_where_it_is_started(tmp_path: Path) -> None:
    """``cd ~/work && scripts/demo --out results`` writes ~/work/results, never <clone>/results;
    ``--out .`` in a folder of the user's is refused, not deleted."""
    from ros_harness import node_env

    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "notes.txt").write_text("mine")
    for out, named in (("results", tmp_path / "results"), (".", tmp_path)):
        result = subprocess.run(
            [sys.executable, "-m", "kinematic_estimator.offline.demo", "--out", out],
            cwd=tmp_path,
            env=node_env(),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 2, result.stdout + result.stderr
        assert f"[demo] {named} exists and is not a demo's output folder: not replacing it" in result.stderr
    assert (tmp_path / "results" / "notes.txt").read_text() == "mine"
    assert not (ROOT / "results").exists()
    script = (ROOT / "scripts" / "demo").read_text()
    assert script.index('caller="$PWD"') < script.index("_venv.sh") < script.index('cd "$caller"')


def test_a_previous_demo_output_is_emptied_never_deleted(tmp_path: Path) -> None:
    from kinematic_estimator.offline.demo import clear_demo_output, default_out_dir, is_demo_output

    assert default_out_dir() == ROOT / "out" / "demo"
    previous = tmp_path / "previous"
    for bag in ("input", "recorded"):
        (previous / bag).mkdir(parents=True)
        (previous / bag / "metadata.yaml").write_text("x")
        (previous / bag / f"{bag}_0.mcap").write_text("x")
    (previous / "record.log").write_text("x")
    (previous / "fig4.png").write_text("x")
    assert is_demo_output(previous) and is_demo_output(tmp_path / "previous" / "input") is False
    clear_demo_output(previous)
    assert previous.is_dir() and list(previous.iterdir()) == []
    (previous / "recorded").mkdir()
    (previous / "recorded" / "mine.txt").write_text("x")
    assert not is_demo_output(previous)
