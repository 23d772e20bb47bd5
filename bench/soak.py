"""A bounded soak: replay (a synthesised 1 kHz bag) -> estimator_node -> ``msg_tools record``.

``python -m bench.soak --duration 60`` (or ``python bench/soak.py``): ``msg_tools synth`` writes a
bag at ``--rate`` Hz for ``--duration`` s; ``estimator_node`` (use_sim_time, config/estimator.yaml),
``msg_tools record`` and ``replay_node`` (publishing /clock, started paused and resumed once the
estimator and the recorder are subscribed:
:func:`kinematic_estimator.offline.resume_replay.resume_when_ready`) run as separate processes on
real DDS, confined to loopback, as the demo runs them (:mod:`kinematic_estimator.offline.demo`).
Then every tactile message that went in is accounted for from the estimator's final /diagnostics
-- lost in transport (DDS dropped it before the estimator took it: overload; counted from the
publisher's sequence numbers), rejected with a counted reason, unpaired, or paired and published --
every published configuration is looked for in the recorded bag, and the estimator's resident
memory (VmRSS from ``/proc/<pid>/status``) is printed at the start and the end.

Prints the counts and exits 0 when every check holds, 1 otherwise; inputs lost in transport are
accounted for, so they are a printed note, not a failure. ``test_reliability_soak`` runs it for
8 s in CI.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # python bench/soak.py
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import ROOT
from kinematic_estimator.interface import (
    CONFIGURATION_TOPIC,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH_TOPICS,
    NODE_NAME,
    PASSIVE_JOINT_TOPIC,
    absolute,
)
from kinematic_estimator.offline.demo import (
    READY_SUBSCRIBERS,
    TACTILE,
    child_env,
    estimator_args,
    replay_args,
    synthesise,
)
from kinematic_estimator.offline.resume_replay import resume_when_ready
from msg_tools.processes import ProcessGroup

__all__ = ["SoakResult", "check", "main", "notes", "rss_kib", "run_soak"]

#: Largest growth of the estimator's RSS from start to end that counts as flat (KiB).
RSS_GROWTH_LIMIT_KIB = 30 * 1024
CONFIGURATION, PASSIVE_JOINT = absolute(CONFIGURATION_TOPIC), absolute(PASSIVE_JOINT_TOPIC)
#: What the recorder records: the inputs, the outputs checked, and the ground truth that the demo's
#: graph wait expects a subscriber for (markers and the passive joint's truth are left out: at
#: 1 kHz on two cores the recorder would compete with the estimator for CPU).
RECORDED = (*TACTILE, CONFIGURATION, PASSIVE_JOINT, GROUND_TRUTH_TOPICS[0], DIAGNOSTICS_TOPIC)
_PAIRING_REJECTS = ("duplicate", "out_of_order", "late")  # the pipeline counts these as rejected too
_PAIRING_KEYS = ("received_right", "received_left", "paired", "duplicate", "out_of_order", "late", "unpaired")


def rss_kib(pid: int) -> int:
    """Resident set size (KiB) of process ``pid``, from ``/proc/<pid>/status`` (VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS in /proc/{pid}/status")


@dataclass
class SoakResult:
    """What one soak measured. ``diagnostics`` holds the final values of the estimator's statuses."""

    sent: list[int] = field(default_factory=lambda: [0, 0])
    recorded_inputs: list[int] = field(default_factory=lambda: [0, 0])
    recorded_configurations: int = 0
    recorded_passive_joints: int = 0
    diagnostics: dict[str, str] = field(default_factory=dict)
    rss_kib: list[int] = field(default_factory=list)  # at the start, after 2 s (warmed up), at the end
    bag_problems: list[str] = field(default_factory=list)
    recorder_lost: dict[str, int] = field(default_factory=dict)  # per topic, from the recorder's summary
    wall_s: float = 0.0

    @property
    def lost(self) -> list[int]:
        """Inputs (right, left) that DDS dropped before the estimator took them, as it counted them."""
        return [self.count(f"{side} lost in transport") for side in ("right", "left")]

    def count(self, key: str) -> int:
        """A diagnostics value as an integer (0 if absent)."""
        return int(self.diagnostics.get(key, "0"))

    @property
    def rejected(self) -> dict[str, int]:
        """Every ``rejected <reason>`` counter of the final diagnostics."""
        return {k.removeprefix("rejected "): int(v) for k, v in self.diagnostics.items() if k.startswith("rejected ")}


def _play(out_dir: Path, env: dict[str, str], duration_s: float, result: SoakResult) -> None:
    """Estimator, recorder and replay up; resume; wait for the end; RSS sampled at start and end."""
    procs = ProcessGroup(env, out_dir)
    try:
        estimator = procs.start(NODE_NAME, estimator_args("-p", "use_sim_time:=true"))
        procs.start("record", ["-m", "msg_tools.cli", "record", str(out_dir / "recorded"), *RECORDED])
        replay = procs.start("replay_node", replay_args(out_dir / "input"))
        if not resume_when_ready(env, 30.0, READY_SUBSCRIBERS):
            raise RuntimeError(f"estimator, recorder or replay did not come up: see {out_dir}/*.log")
        result.rss_kib.append(rss_kib(estimator.pid))
        time.sleep(min(2.0, duration_s / 2))
        result.rss_kib.append(rss_kib(estimator.pid))
        status = replay.wait(duration_s * 3 + 60)
        if status != 0:
            raise RuntimeError(f"replay_node exited with {status}: see {out_dir}/replay_node.log")
        time.sleep(2.5)  # the last outputs and two more /diagnostics (1 s period) reach the recorder
        result.rss_kib.append(rss_kib(estimator.pid))
        if procs.stop(NODE_NAME) != 0:
            raise RuntimeError(f"estimator_node did not exit cleanly: see {out_dir}/estimator_node.log")
        procs.stop("record")
        result.recorder_lost = recorder_losses((out_dir / "record.log").read_text())
    finally:
        procs.stop_all()


def recorder_losses(log: str) -> dict[str, int]:
    """Per topic, the messages ``msg_tools record`` says it lost (``/topic N (lost K)`` in its summary)."""
    summary = next((line for line in reversed(log.splitlines()) if line.startswith("recorded ")), "")
    return {topic: int(lost) for topic, lost in re.findall(r"(/[\w/]+) \d+ \(lost (\d+)\)", summary)}


def _read_back(out_dir: Path, result: SoakResult) -> None:
    """Counts of the input bag; every message of the recorded bag decoded (counted per topic), and
    the last value of every diagnostics key. A warning or error of the reader is a bag problem."""
    from msg_tools.bag import BagReader
    from msg_tools.errors import BagError, BagWarning

    with BagReader(out_dir / "input", topics=list(TACTILE)) as reader:
        result.sent = [reader.info.topic(t).message_count for t in TACTILE]
    counts: dict[str, int] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", BagWarning)
        try:
            with BagReader(out_dir / "recorded") as reader:
                for raw, msg in reader.decoded():
                    counts[raw.topic] = counts.get(raw.topic, 0) + 1
                    if raw.topic == DIAGNOSTICS_TOPIC:
                        _take_diagnostics(msg, result.diagnostics)
                listed = {t.name: t.message_count for t in reader.info.topics}
        except BagError as exc:
            result.bag_problems.append(str(exc))
            listed = counts
    result.bag_problems += [str(w.message) for w in caught if issubclass(w.category, BagWarning)]
    if listed != counts:
        result.bag_problems.append(f"the bag lists {listed}, its messages are {counts}")
    result.recorded_inputs = [counts.get(t, 0) for t in TACTILE]
    result.recorded_configurations = counts.get(CONFIGURATION, 0)
    result.recorded_passive_joints = counts.get(PASSIVE_JOINT, 0)


def _take_diagnostics(msg: Any, into: dict[str, str]) -> None:
    for status in msg.status:
        if status.name.startswith(f"{NODE_NAME}: "):
            into.update({kv.key: kv.value for kv in status.values})


def run_soak(out_dir: Path, duration_s: float, rate_hz: float = 1000.0, domain_id: int | None = None) -> SoakResult:
    """Synthesise, play through estimator and recorder over DDS, read back; raises RuntimeError on a failed step."""
    started = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("input", "recorded"):
        if (out_dir / stale).exists():
            shutil.rmtree(out_dir / stale)
    if domain_id is None:
        domain_id = int(os.environ.get("ROS_DOMAIN_ID") or 1 + os.getpid() % 100)
    env = child_env(domain_id)
    result = SoakResult()
    synthesise(out_dir / "input", rate_hz=rate_hz, duration_s=duration_s)
    _play(out_dir, env, duration_s, result)
    _read_back(out_dir, result)
    result.wall_s = time.monotonic() - started
    return result


def check(result: SoakResult) -> list[str]:
    """Every check that does not hold (empty: every input accounted for, recorded bag complete, RSS flat).

    Messages lost in transport (DDS dropped them because the estimator or the recorder fell behind:
    overload) are accounted for -- both count them from the publisher's sequence numbers -- so they
    are not a failure here; :func:`notes` reports them. The recorded bag is complete when it holds
    every message the recorder did not report lost.
    """
    r = result
    failures = []
    received = r.count("received_right") + r.count("received_left")
    before_pairing = sum(v for k, v in r.rejected.items() if k not in _PAIRING_REJECTS)
    if sum(r.lost) + received + before_pairing != sum(r.sent):
        failures.append(
            f"sent {sum(r.sent)} != lost {sum(r.lost)} + received {received} + rejected before pairing {before_pairing}"
        )
    accounted = 2 * r.count("paired") + sum(r.count(k) for k in _PAIRING_KEYS[3:])
    if accounted != received:
        failures.append(f"received {received} != 2 x paired + duplicate + out_of_order + late + unpaired = {accounted}")
    unusable = sum(r.count(f"samples {f}") for f in ("nonfinite_input", "singular", "negative_length"))
    explained = r.count("published") + unusable + r.count("dropped on reset")
    if explained != r.count("paired"):
        failures.append(f"paired {r.count('paired')} != published + unusable + dropped on reset = {explained}")
    lost = r.recorder_lost
    configurations = r.recorded_configurations + lost.get(CONFIGURATION, 0)
    joints = r.recorded_passive_joints + lost.get(PASSIVE_JOINT, 0)
    if configurations != r.count("published") or joints != r.count("published"):
        failures.append(
            f"published {r.count('published')}, recorded {r.recorded_configurations} configurations "
            f"and {r.recorded_passive_joints} passive joints (the recorder lost {lost})"
        )
    if [r.recorded_inputs[i] + lost.get(t, 0) for i, t in enumerate(TACTILE)] != r.sent:
        failures.append(f"sent {r.sent} but the recorder got {r.recorded_inputs} (it lost {lost})")
    if len(r.rss_kib) != 3 or r.rss_kib[2] - r.rss_kib[1] > RSS_GROWTH_LIMIT_KIB:
        failures.append(f"estimator RSS {r.rss_kib} KiB: grew more than {RSS_GROWTH_LIMIT_KIB} KiB after warm-up")
    failures += [f"recorded bag: {problem}" for problem in r.bag_problems]
    return failures


def notes(result: SoakResult) -> list[str]:
    """What held but deserves a word: messages lost in transport, counted (a process was overloaded)."""
    out = []
    if any(result.lost):
        share = sum(result.lost) / max(1, sum(result.sent))
        out.append(f"{sum(result.lost)} inputs ({share:.2%}) lost in transport, counted: the estimator fell behind")
    if any(result.recorder_lost.values()):
        out.append(f"the recorder lost (counted) {result.recorder_lost}: it fell behind")
    return out


def format_result(result: SoakResult, failures: Sequence[str]) -> str:
    """The printed report."""
    r, rej = result, result.rejected
    rss = " -> ".join(f"{k / 1024:.1f} MiB" for k in r.rss_kib)
    lines = [
        f"sent (right, left)              : {r.sent[0]}, {r.sent[1]}",
        f"lost in transport (right, left) : {r.lost[0]}, {r.lost[1]}",
        f"received for pairing            : {r.count('received_right')}, {r.count('received_left')}",
        f"rejected (reason: count)        : {dict(sorted(rej.items())) or 'none'}",
        f"paired / unpaired / late        : {r.count('paired')} / {r.count('unpaired')} / {r.count('late')}",
        f"duplicate / out_of_order        : {r.count('duplicate')} / {r.count('out_of_order')}",
        f"published (diagnostics)         : {r.count('published')} "
        f"({r.count('published without rates (warm-up)')} without rates, warm-up)",
        f"time jumps / filter restarts    : {r.count('time jumps')} / {r.count('filter restarts')}",
        f"recorded inputs (right, left)   : {r.recorded_inputs[0]}, {r.recorded_inputs[1]}",
        f"recorded configurations, joints : {r.recorded_configurations}, {r.recorded_passive_joints}",
        f"estimator RSS start, 2 s, end   : {rss}",
        f"wall time                       : {r.wall_s:.1f} s",
        *(f"note: {note}" for note in notes(r)),
        "checks: " + ("all passed" if not failures else "FAILED: " + "; ".join(failures)),
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench.soak", description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="bag duration (s)")
    parser.add_argument("--rate", type=float, default=1000.0, help="tactile sample rate (Hz)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "soak", help="output folder")
    parser.add_argument(
        "--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else from the pid)"
    )
    args = parser.parse_args(argv)
    try:
        result = run_soak(args.out, args.duration, args.rate, args.domain_id)
    except RuntimeError as exc:
        print(f"[soak] failed: {exc}", file=sys.stderr)
        return 1
    failures = check(result)
    print(format_result(result, failures))
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
