"""``msg_tools estimate --offline``: moving arms against the exact truth, and the progress of each phase.

The synthetic bags carry the exact ground truth (closed-form angles, offsets and everything eqs.
7, 11-19 give from them), so the smoothed estimates are checked as the node's are
(test_estimator_node.py::test_moving_arms_enter_the_rates, same tolerances).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from geometry_msgs.msg import PointStamped

from kinematic_estimator.conversions import stamp_to_ns
from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.interface import CONFIGURATION_TOPIC, LEFT_OFFSET_TOPIC, absolute
from kinematic_estimator.offline.estimate import estimate_bag
from kinematic_estimator.offline.synth import Scenario, SineTerm, ground_truth, trajectory, write_bag
from msg_tools.bag import BagReader, BagWriter
from msg_tools.stamps import ns_to_stamp

MOVING = ((SineTerm(0.3, 0.5),), (SineTerm(0.2, 0.4, 0.7),))  # the node test's relative motion of the arms


def _configurations(bag: Path) -> list:
    with BagReader(bag, topics=[absolute(CONFIGURATION_TOPIC)]) as reader:
        return [msg for _raw, msg in reader.decoded()]


def _worst_errors(configs, traj, truth, warmup_s: float = 0.5) -> np.ndarray:
    """Max |error| of positions, velocities, accelerations against the truth (d from the first output)."""
    index = {int(s): i for i, s in enumerate(traj.stamps_ns)}
    first = index[stamp_to_ns(configs[0].header.stamp)]
    worst = np.zeros(3)
    for msg in configs:
        i = index[stamp_to_ns(msg.header.stamp)]
        point = msg.points[0]
        d = truth.d[i] - truth.d[first]
        rows = [
            [*traj.theta[i], *truth.l[i], *d, traj.theta[i, 1] - traj.theta[i, 0]],
            [*traj.theta_rate[i], *truth.l_rate[i], *truth.d_rate[i], np.diff(traj.theta_rate[i])[0]],
            [*traj.theta_accel[i], *truth.l_accel[i], *truth.d_accel[i], np.diff(traj.theta_accel[i])[0]],
        ]
        got = [point.positions, point.velocities, point.accelerations]
        late = (traj.stamps_ns[i] - traj.stamps_ns[0]) * 1e-9 >= warmup_s
        for k in range(3 if late else 1):
            worst[k] = max(worst[k], np.abs(np.asarray(got[k]) - rows[k]).max())
    return worst


def test_moving_arms_offline_match_the_exact_truth(tmp_path: Path) -> None:
    config = estimator_config(default_values() | {"left_arm_offset_source": "topic"})
    scenario = Scenario(duration_s=2.5, noise_rad=0.0, offset_accel_terms=MOVING)
    write_bag(tmp_path / "in", scenario, config)
    traj = trajectory(scenario, config.geometry.left_arm_offset_m)
    truth = ground_truth(traj, config)
    fixed = ground_truth(trajectory(Scenario(duration_s=2.5), config.geometry.left_arm_offset_m), config)
    assert np.abs(truth.l_rate - fixed.l_rate).max() > 0.05, "the test motion must matter"
    summary = estimate_bag(tmp_path / "in", tmp_path / "out", config, offline=True)
    configs = _configurations(tmp_path / "out")
    assert summary.published == len(configs) == len(traj.stamps_ns)
    worst = _worst_errors(configs, traj, truth)
    assert (worst < [2e-4, 3e-2, 0.8]).all(), worst  # the live path's tolerances; measured ~(2e-5, 3e-3, 0.14)
    ignoring = estimator_config(default_values() | {"left_arm_offset_source": "parameter"})
    estimate_bag(tmp_path / "in", tmp_path / "ignoring", ignoring, offline=True)
    assert _worst_errors(_configurations(tmp_path / "ignoring"), traj, truth)[1] > 0.05  # the offset matters


def test_offline_with_the_offset_starting_late_uses_the_parameter_until_then(tmp_path: Path) -> None:
    """left_arm_offset_source: auto, as online: the parameter until the topic starts, then the topic
    (from the stale timeout before its first sample on, the smoother knowing the future)."""
    config = estimator_config(default_values())
    write_bag(tmp_path / "fixed", Scenario(duration_s=2.0, noise_rad=0.0), config)  # stamps 1.0 - 3.0 s
    late = tmp_path / "late"
    with BagReader(tmp_path / "fixed") as reader, BagWriter(late) as writer:
        for topic in reader.info.topics:
            writer.add_topic(topic.name, topic.type)
        for raw in reader.messages():
            writer.write_raw(raw.topic, raw.data, raw.log_time_ns)
            if raw.topic.endswith("left/contact_angle") and raw.log_time_ns >= 2_000_000_000:
                offset = PointStamped()
                offset.header.stamp = ns_to_stamp(raw.log_time_ns)
                offset.point.x, offset.point.y = -0.62, 0.01  # where the arm really is: 2 cm off the parameter
                writer.write(absolute(LEFT_OFFSET_TOPIC), offset, raw.log_time_ns)
    estimate_bag(late, tmp_path / "out", config, offline=True)
    estimate_bag(tmp_path / "fixed", tmp_path / "fixed_out", config, offline=True)
    configs, reference = _configurations(tmp_path / "out"), _configurations(tmp_path / "fixed_out")
    assert [m.header.stamp for m in configs] == [m.header.stamp for m in reference]
    stamps = np.array([stamp_to_ns(m.header.stamp) for m in configs])
    l1, d1 = (np.array([m.points[0].positions[k] for m in configs]) for k in (2, 4))
    l1_fixed = np.array([m.points[0].positions[2] for m in reference])
    topic = stamps >= 2_000_000_000 - config.stale_timeout_ns
    np.testing.assert_array_equal(l1[~topic], l1_fixed[~topic])  # the parameter's numbers
    assert np.abs(l1[topic] - l1_fixed[topic]).max() > 5e-3  # the topic's offset moves l
    assert d1[topic][0] == 0.0 and d1[~topic][0] == 0.0  # the sliding reference restarts at the switch


def test_progress_covers_the_tactile_input_and_every_phase(tmp_path: Path) -> None:
    config = estimator_config(default_values())
    write_bag(tmp_path / "in", Scenario(duration_s=3.0, rate_hz=1000.0, noise_rad=1e-3), config)  # with truth
    for offline, phases in ((False, ["read"]), (True, ["read", "tune", "smooth", "write"])):
        reports: list[tuple[str, int, int]] = []
        estimate_bag(
            tmp_path / "in",
            tmp_path / f"out{offline}",
            config,
            offline=offline,
            progress=lambda *r, to=reports: to.append(r),
        )
        seen = list(dict.fromkeys(phase for phase, _done, _total in reports))
        assert seen == phases
        for phase in phases:
            mine = [(done, total) for p, done, total in reports if p == phase]
            assert [d for d, _ in mine] == sorted(d for d, _ in mine) and len({t for _, t in mine}) == 1
            assert mine[-1][0] == mine[-1][1] > 0, (phase, mine[-1])  # 100 % at the end of each phase
        assert next(total for p, _d, total in reports if p == "read") == 6000  # tactile only, not the truth


def test_the_tuning_phase_chooses_each_contacts_smoother(tmp_path: Path) -> None:
    """Phase 2's plug point (for the self-tuning): what it returns is what the smoother uses."""
    import dataclasses

    from kinematic_estimator.core.differentiation.model import process_noise_density
    from kinematic_estimator.offline.smoothing import ContactTuning

    fixed = {"filter.model": "constant_jerk", "filter.bandwidth_hz": 6.0, "filter.noise_rad": 1e-3}
    config = estimator_config(default_values() | fixed)  # the default here is the configuration's q
    write_bag(tmp_path / "in", Scenario(duration_s=2.0, rate_hz=500.0, noise_rad=1e-3), config)
    seen: list[tuple[int, int]] = []

    def slower(contact, stamps, angles, filter_config):
        seen.append((contact, stamps.size))
        assert stamps.size == angles.size and filter_config == config.filter
        return ContactTuning(dataclasses.replace(filter_config, bandwidth_hz=3.0))

    estimate_bag(tmp_path / "in", tmp_path / "tuned", config, offline=True, tuning=slower)
    assert seen == [(0, 1000), (1, 1000)]
    three = dataclasses.replace(config, filter=dataclasses.replace(config.filter, bandwidth_hz=3.0))
    estimate_bag(tmp_path / "in", tmp_path / "three", three, offline=True)
    assert _configurations(tmp_path / "tuned") == _configurations(tmp_path / "three")

    q = process_noise_density(config.filter.noise_rad, 2e-3, config.filter.bandwidth_hz, config.filter.order)

    def per_interval(contact, stamps, angles, filter_config):  # one q per interval, all the default's
        return ContactTuning(filter_config, np.full(stamps.size - 1, q))

    estimate_bag(tmp_path / "in", tmp_path / "per_interval", config, offline=True, tuning=per_interval)
    estimate_bag(tmp_path / "in", tmp_path / "default", config, offline=True)
    assert _configurations(tmp_path / "per_interval") == _configurations(tmp_path / "default")


class _Terminal:
    """A stream that says it is a terminal, recording what is drawn."""

    def __init__(self, tty: bool) -> None:
        self.tty, self.text = tty, ""

    def isatty(self) -> bool:
        return self.tty

    def write(self, text: str) -> None:
        self.text += text

    def flush(self) -> None:
        pass


def test_progress_line_on_a_terminal_and_nothing_on_a_pipe() -> None:
    from kinematic_estimator.offline.progress import TerminalProgress

    now = [0.0]
    terminal, pipe = _Terminal(True), _Terminal(False)
    for stream in (terminal, pipe):
        progress = TerminalProgress(stream, clock=lambda: now[0])
        now[0] = 0.0
        progress("read", 0, 1000)
        now[0] = 2.0
        progress("read", 500, 1000)
        now[0] = 3.0
        progress("smooth", 0, 4000)
        now[0] = 4.0
        progress("smooth", 4000, 4000)
        progress.close()
    assert pipe.text == ""
    lines = terminal.text.split("\r")
    assert "reading" in lines[2] and " 50.0%" in lines[2] and "250 msg/s" in lines[2] and "0:02 left" in lines[2]
    assert "smoothing" in lines[-1] and "100.0%" in lines[-1] and "4,000 samples/s" in lines[-1]
    assert terminal.text.endswith("\n")
