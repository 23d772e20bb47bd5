"""The main job, end to end: ``scripts/demo`` (``python -m msg_tools.demo``).

1. ``msg_tools synth`` writes the paper's scenario (section 5.4) as a bag, with seeded noise;
2. ``estimator_node`` (use_sim_time), ``msg_tools record`` and then ``replay_node`` (publishing
   /clock) run as separate processes on real DDS, confined to loopback;
3. the recorded bag -- tactile inputs, estimator outputs, diagnostics, ground truth, each logged at
   its receipt time -- is summarised: samples in and out, what was dropped or rejected, end-to-end
   latency, the error of every estimated quantity, and the paper's three conclusions checked on
   this run; ``msg_tools plot`` draws Fig. 4 from it.

Every child process is stopped on success, failure and Ctrl-C. Exit status 0 when every check
passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinematic_estimator.conversions import stamp_to_ns
from msg_tools.bag import BagReader
from msg_tools.evaluate import Evaluation, evaluate_bag

__all__ = ["DemoSummary", "main"]

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
TACTILE = ("/tactile/right/contact_angle", "/tactile/left/contact_angle")
OUTPUTS = ("/object/configuration", "/object/passive_joint", "/object/markers")
RECORDED = (*TACTILE, *OUTPUTS, "/ground_truth/configuration", "/ground_truth/passive_joint", "/diagnostics")

#: What the demo promises on its default scenario (noise 1e-3 rad, 100 Hz): RMS bounds, SI units.
ERROR_BOUNDS = {
    "l1": 2e-3,
    "l2": 2e-3,
    "p3x": 2e-3,
    "p3y": 2e-3,
    "l1'": 0.05,
    "l2'": 0.05,
    "d1'": 0.05,
    "d2'": 0.05,
    "l1''": 1.5,
    "l2''": 1.5,
    "d1''": 1.5,
    "d2''": 1.5,
    "p3x''": 1.5,
    "p3y''": 1.5,
}


@dataclass
class DemoSummary:
    """What the demo measured; ``failures`` lists every check that did not hold."""

    samples_in: list[int] = field(default_factory=lambda: [0, 0])
    configurations_out: int = 0
    pairing: dict[str, str] = field(default_factory=dict)
    latency_ms: tuple[float, float] = (float("nan"), float("nan"))
    evaluation: Evaluation | None = None
    conclusions: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


def _env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_DOMAIN_ID=str(domain_id),
        PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]),
        PYTHONUNBUFFERED="1",
        RCUTILS_COLORIZED_OUTPUT="0",
    )
    return env


class Processes:
    """Children started in their own sessions; :meth:`stop_all` SIGINTs them, then kills what hangs."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env, self.log_dir, self.children = env, log_dir, {}

    def start(self, name: str, args: Sequence[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 -- closed in stop_all
        process = subprocess.Popen(
            [sys.executable, *args],
            env=self.env,
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.children[name] = (process, log)
        return process

    def stop(self, name: str, timeout_s: float = 10.0) -> int:
        process, log = self.children.pop(name)
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        log.close()
        return process.returncode

    def stop_all(self) -> None:
        for name in list(self.children):
            self.stop(name)


@contextlib.contextmanager
def _processes(env: dict[str, str], log_dir: Path) -> Iterator[Processes]:
    processes = Processes(env, log_dir)
    previous = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        yield processes
    finally:
        processes.stop_all()
        signal.signal(signal.SIGTERM, previous)


_GRAPH_WAIT = """
import rclpy, sys, time
from std_srvs.srv import Trigger
rclpy.init()
node = rclpy.create_node("demo_graph_probe")
deadline = time.monotonic() + float(sys.argv[1])
def ready():
    tactile = all(node.count_subscribers(t) >= 2 for t in sys.argv[2:4])  # estimator and recorder
    truth = node.count_subscribers("/ground_truth/configuration") >= 1
    return tactile and truth and node.count_subscribers("/object/configuration") >= 1
while time.monotonic() < deadline and not ready():
    time.sleep(0.1)
if not ready():
    sys.exit(1)
time.sleep(0.5)  # both ends of each match see it
client = node.create_client(Trigger, "/replay_node/resume")
if not client.wait_for_service(timeout_sec=10.0):
    sys.exit(2)
future = client.call_async(Trigger.Request())
rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
sys.exit(0 if future.done() and future.result().success else 3)
"""


def _resume_when_ready(env: dict[str, str], timeout_s: float) -> bool:
    """Resume the (paused) replay once estimator and recorder subscribe to everything it publishes."""
    result = subprocess.run(
        [sys.executable, "-c", _GRAPH_WAIT, str(timeout_s), *TACTILE], env=env, timeout=timeout_s + 30
    )
    return result.returncode == 0


def run_pipeline(out_dir: Path, env: dict[str, str], rate: float) -> None:
    """Synthesise, then estimator + recorder + replay over DDS; leaves ``out_dir/recorded``."""
    synth = subprocess.run(
        [sys.executable, "-m", "msg_tools.cli", "synth", str(out_dir / "input"), "--overwrite"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if synth.returncode != 0:
        raise RuntimeError(f"synth failed: {synth.stderr.strip()}")
    print(f"[demo] {synth.stdout.strip()}")
    with _processes(env, out_dir) as procs:
        procs.start(
            "estimator_node",
            [
                "-m",
                "kinematic_estimator.estimator_node",
                "--ros-args",
                "--params-file",
                str(CONFIG / "estimator.yaml"),
                "-p",
                "use_sim_time:=true",
            ],
        )
        procs.start("record", ["-m", "msg_tools.cli", "record", str(out_dir / "recorded"), *RECORDED])
        replay = procs.start(
            "replay_node",
            [
                "-m",
                "kinematic_estimator.replay_node",
                "--ros-args",
                "-p",
                f"bag:={out_dir / 'input'}",
                "-p",
                "publish_clock:=true",
                "-p",
                f"rate:={rate}",
                "-p",
                "start_paused:=true",
            ],
        )
        if not _resume_when_ready(env, 30.0):
            raise RuntimeError(f"estimator, recorder or replay did not come up: see {out_dir}/*.log")
        print("[demo] estimator_node, recorder and replay_node up; replaying")
        status = replay.wait(300)
        if status != 0:
            raise RuntimeError(f"replay_node exited with {status}: see {out_dir}/replay_node.log")
        time.sleep(1.5)  # the last outputs and one more /diagnostics reach the recorder
        procs.stop("estimator_node")
        procs.stop("record")


def _latency_ms(out_dir: Path) -> tuple[float, float, list[int], int]:
    """(median, p99) ms from the later tactile input of a pair to the output, as the recorder saw them."""
    received: dict[int, int] = {}
    counts = [0, 0]
    latencies, outputs = [], 0
    with BagReader(out_dir / "recorded", topics=[*TACTILE, OUTPUTS[0]]) as reader:
        for raw, msg in reader.decoded():
            stamp = stamp_to_ns(msg.header.stamp)
            if raw.topic in TACTILE:
                counts[TACTILE.index(raw.topic)] += 1
                received[stamp] = max(received.get(stamp, 0), raw.log_time_ns)
            else:
                outputs += 1
                if stamp in received:
                    latencies.append((raw.log_time_ns - received[stamp]) * 1e-6)
    if not latencies:
        return float("nan"), float("nan"), counts, outputs
    return float(np.median(latencies)), float(np.percentile(latencies, 99)), counts, outputs


def _last_diagnostics(out_dir: Path) -> dict[str, str]:
    pairing: dict[str, str] = {}
    with BagReader(out_dir / "recorded", topics=["/diagnostics"]) as reader:
        for _raw, msg in reader.decoded():
            for status in msg.status:
                if status.name.endswith(": pairing") or status.name.endswith(": tactile inputs"):
                    pairing.update({kv.key: kv.value for kv in status.values})
    return pairing


def _velocities(out_dir: Path, topic: str) -> dict[int, list[float]]:
    """Stamp -> [theta1', theta2', l1', l2', d1', d2', q3'] of a configuration topic (warm-up left out)."""
    rates = {}
    with BagReader(out_dir / "recorded", topics=[topic]) as reader:
        for _raw, msg in reader.decoded():
            if len(msg.points[0].velocities):
                rates[stamp_to_ns(msg.header.stamp)] = list(msg.points[0].velocities)
    return rates


def _conclusions(out_dir: Path, summary: DemoSummary) -> None:
    """The paper's three conclusions, each with the number from this run that supports it.

    (1) is about the motion itself, so it is counted on the exact ground truth (rolling: |theta_i'|
    > 1e-3 rad/s, sliding: |d_i'| > 1e-4 m/s), and the estimate's sign agreement says how much of it
    the estimator sees from the noisy angles.
    """
    estimated, truth = _velocities(out_dir, OUTPUTS[0]), _velocities(out_dir, "/ground_truth/configuration")
    stamps = sorted(set(estimated) & set(truth))
    est, tru = np.array([estimated[s] for s in stamps]), np.array([truth[s] for s in stamps])
    rolling, sliding = np.abs(tru[:, :2]) > 1e-3, np.abs(tru[:, 4:6]) > 1e-4
    neither = ~rolling.any(axis=1)
    for i, name in enumerate(("right (s1)", "left (s2)")):
        agree = np.mean(np.sign(est[:, 4 + i]) == np.sign(tru[:, 4 + i]))
        summary.conclusions.append(
            f"(1) {name}: rolls in {int(rolling[:, i].sum())} of {len(tru)} samples and slides in "
            f"{int((rolling[:, i] & sliding[:, i]).sum())} of them; rolling without sliding: "
            f"{int((rolling[:, i] & ~sliding[:, i]).sum())} samples (the instants where d{i + 1}' crosses zero), "
            f"sliding with neither contact rolling: {int((sliding[:, i] & neither).sum())}; "
            f"the estimate has the sign of d{i + 1}' right in {agree:.0%} of samples"
        )
    ev = summary.evaluation
    if ev is not None:
        summary.conclusions.append(
            "(2) configuration from the contact angles alone: RMS error l1 "
            f"{ev.row('l1').rms * 1e3:.2f} mm, l2 {ev.row('l2').rms * 1e3:.2f} mm, "
            f"p3 ({ev.row('p3x').rms * 1e3:.2f}, {ev.row('p3y').rms * 1e3:.2f}) mm"
        )
        summary.conclusions.append(
            "(3) link and sliding rates from the rolling rates: RMS error "
            + ", ".join(f"{q} {ev.row(q).rms:.3g} {ev.row(q).unit}" for q in ("l1'", "d1'", "l1''", "d1''", "p3x''"))
        )


def summarise(out_dir: Path, arm_radius_m: float) -> DemoSummary:
    """Read the recorded bag and check what the demo promises."""
    summary = DemoSummary()
    median, p99, summary.samples_in, summary.configurations_out = _latency_ms(out_dir)
    summary.latency_ms = (median, p99)
    summary.pairing = _last_diagnostics(out_dir)
    summary.evaluation = evaluate_bag(out_dir / "recorded")
    _conclusions(out_dir, summary)
    expected = summary.samples_in[0]
    if summary.samples_in[0] != summary.samples_in[1] or summary.configurations_out != expected:
        summary.failures.append(f"samples in {summary.samples_in} but {summary.configurations_out} configurations out")
    for key in ("unpaired", "late", "duplicate", "out_of_order", "dropped on reset"):
        if summary.pairing.get(key, "0") != "0":
            summary.failures.append(f"{key}: {summary.pairing[key]}")
    for quantity, bound in ERROR_BOUNDS.items():
        rms = summary.evaluation.row(quantity).rms
        if not rms <= bound:
            summary.failures.append(f"RMS error of {quantity} {rms:.3g} above its bound {bound:g}")
    return summary


def format_summary(summary: DemoSummary, out_dir: Path) -> str:
    """The printed result of the demo."""
    ev = summary.evaluation
    lines = [
        "",
        "=== kinematic_estimator demo: the paper's scenario, replayed through estimator_node over DDS ===",
        f"samples in (right, left)      : {summary.samples_in[0]}, {summary.samples_in[1]}",
        f"configurations out            : {summary.configurations_out}",
        "paired / unpaired / late      : "
        f"{summary.pairing.get('paired', '?')} / {summary.pairing.get('unpaired', '?')} / "
        f"{summary.pairing.get('late', '?')}",
        f"published without rates       : {summary.pairing.get('published without rates (warm-up)', '?')} "
        "(filter warm-up: positions only)",
        f"end-to-end latency            : median {summary.latency_ms[0]:.2f} ms, p99 {summary.latency_ms[1]:.2f} ms",
        "",
        "RMS error against the ground truth (selected; full table below):",
    ]
    if ev is not None:
        for quantity in ERROR_BOUNDS:
            row = ev.row(quantity)
            lines.append(f"  {quantity:7s} {row.rms:10.3g} {row.unit:7s} (bound {ERROR_BOUNDS[quantity]:g})")
    lines += ["", "The paper's conclusions, checked on this run:", *("  " + c for c in summary.conclusions), ""]
    lines.append("checks: " + ("all passed" if not summary.failures else "FAILED: " + "; ".join(summary.failures)))
    lines += [
        f"recorded bag : {out_dir / 'recorded'}  (msg_tools info / echo / evaluate it)",
        f"figure       : {out_dir / 'fig4.png'}",
        f"logs         : {out_dir}/*.log",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "demo", help="output folder (replaced)")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor")
    parser.add_argument("--domain-id", type=int, default=1 + os.getpid() % 100, help="ROS_DOMAIN_ID for the run")
    args = parser.parse_args(argv)
    started = time.monotonic()
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    env = _env(args.domain_id)
    try:
        run_pipeline(args.out, env, args.rate)
    except KeyboardInterrupt:
        print("[demo] interrupted: all processes stopped", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"[demo] failed: {exc}", file=sys.stderr)
        return 1
    from kinematic_estimator.core.config import load_parameter_file
    from msg_tools.evaluate import format_table
    from msg_tools.plot import plot_bag

    arm_radius = load_parameter_file(CONFIG / "estimator.yaml")["arm_radius"]
    summary = summarise(args.out, arm_radius)
    plot_bag(args.out / "recorded", args.out / "fig4.png")
    print(format_summary(summary, args.out))
    print("\nFull error table (msg_tools evaluate):\n" + format_table(summary.evaluation))
    print(f"\n[demo] finished in {time.monotonic() - started:.1f} s")
    return 0 if not summary.failures else 1


if __name__ == "__main__":
    sys.exit(main())
