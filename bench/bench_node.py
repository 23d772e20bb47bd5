"""Part 1: ``estimator_node`` throughput and latency over DDS, against a relay that does no work.

For each node under test -- :mod:`bench.relay_node` (pairs, republishes, computes nothing) and
``estimator_node`` (``publish_markers:=false``) -- three processes run beside it: the node, a
sender and a receiver (:mod:`bench.node_driver`). The sender publishes a fixed number of pairs at
each rate in turn; the receiver records when each output arrives. Per rate:

* sent rate: pairs / s the sender actually achieved (it must not be the bottleneck);
* delivered: outputs received / pairs sent (inputs are best effort, depth 100: an overloaded node
  drops);
* latency: receipt of the output at the receiver minus the moment the pair's second message was
  handed to rclpy by the sender (median, p99), matched by header stamp;
* CPU: the node process's user + system time over the rate's window (``/proc/<pid>/stat``), as a
  share of one core while sending and per pair.

Then, to tell the node's own work from the executor's and the middleware's: the nodes' tactile
callbacks alone, called in-process with deserialised messages (``node_driver callbacks``): CPU
per pair and, from cProfile, where it goes.

Run: ``python -m bench.bench_node [--quick]`` (or as part of ``python -m bench``).
"""

from __future__ import annotations

import argparse
import json
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.common import OUT_DIR, ROOT, child_env, domain_id, percentiles, print_table
from msg_tools.processes import stop_process

__all__ = ["HEADER", "NODES", "RateResult", "main", "run"]

HEADER = "== 1. Node throughput and latency: estimator_node against a relay (DDS, loopback) =="
RATES_HZ = (100.0, 500.0, 1000.0, 2000.0, 5000.0)
PAIRS, QUICK_PAIRS = 2000, 150
NODES = {
    "relay": ["-m", "bench.relay_node"],
    "estimator": ["-m", "kinematic_estimator.estimator_node", "--ros-args", "-p", "publish_markers:=false"],
}
#: What-if nodes (``--what-if``): the estimator with one change each, see their modules.
_NO_MARKERS = ["--ros-args", "-p", "publish_markers:=false"]
WHAT_IF = {
    "est.packed": ["-m", "bench.packed_estimator_node", *_NO_MARKERS],  # outputs packed, published as bytes
    "relay.events": ["-m", "bench.events_node", "bench.relay_node:RelayNode"],  # the events executor
    "est.events": ["-m", "bench.events_node", "kinematic_estimator.estimator_node:EstimatorNode", *_NO_MARKERS],
    "est.packed.events": ["-m", "bench.events_node", "bench.packed_estimator_node:PackedEstimatorNode", *_NO_MARKERS],
}
_READY_TIMEOUT_S = 60.0
_SUSTAINED = 0.95  # a node "sustains" a rate when it delivers everything at >= 95 % of the target send rate
_LATENCY_TARGET = 1.25


@dataclass(frozen=True)
class RateResult:
    """What one node did at one rate."""

    node: str
    rate_hz: float
    sent: int
    sent_rate_hz: float
    delivered: int
    latency_ms: tuple[float, float]  # median, p99
    cpu_share: float  # node CPU s / sending s (1.0 = one core)
    cpu_us_per_pair: float
    driver_cpu_share: float

    @property
    def complete(self) -> bool:
        """Every pair came out."""
        return self.delivered == self.sent

    @property
    def sustained(self) -> bool:
        """Everything delivered while the sender kept (nearly) the target rate."""
        return self.complete and self.sent_rate_hz >= _SUSTAINED * self.rate_hz


class _Child:
    """A child process whose stdout lines are collected by a thread (reads with a timeout)."""

    def __init__(self, args: Sequence[str], env: dict[str, str], log: Path | None = None) -> None:
        self._log = open(log, "w") if log is not None else None  # noqa: SIM115 - closed in stop()
        self.process = subprocess.Popen(
            [sys.executable, *args],
            cwd=ROOT,
            env=env,
            stdin=subprocess.PIPE,
            stdout=self._log or subprocess.PIPE,
            stderr=self._log or subprocess.PIPE,
            text=True,
        )
        self._lines: queue.Queue[str | None] = queue.Queue()
        if self._log is None:
            threading.Thread(target=self._pump, daemon=True).start()
            threading.Thread(target=self._drain_stderr, daemon=True).start()
        self.stderr: list[str] = []

    def _pump(self) -> None:
        for line in self.process.stdout:  # type: ignore[union-attr]
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def _drain_stderr(self) -> None:
        for line in self.process.stderr:  # type: ignore[union-attr]
            self.stderr.append(line)

    def read_line(self, timeout_s: float) -> str:
        """The next stdout line; RuntimeError on timeout or exit."""
        try:
            line = self._lines.get(timeout=timeout_s)
        except queue.Empty:
            raise RuntimeError(f"{self.process.args}: no output within {timeout_s:g} s") from None
        if line is None:
            tail = "".join(self.stderr[-20:])
            raise RuntimeError(f"{self.process.args}: exited ({self.process.poll()}) early:\n{tail}")
        return line

    def write_line(self, text: str) -> None:
        """Send one line to the child's stdin."""
        self.process.stdin.write(text + "\n")  # type: ignore[union-attr]
        self.process.stdin.flush()  # type: ignore[union-attr]

    def close_stdin(self) -> None:
        """EOF on the child's stdin."""
        self.process.stdin.close()  # type: ignore[union-attr]

    def stop(self) -> None:
        """SIGINT (then SIGKILL) and close the log."""
        stop_process(self.process)
        if self._log is not None:
            self._log.close()


def _run_node(name: str, rates: Sequence[float], pairs: int, drain_s: float, domain: int) -> list[RateResult]:
    """Start the node, the receiver and the sender; send every rate; collect and summarise."""
    env = child_env(domain)
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    node = _Child((NODES | WHAT_IF)[name], env, log=OUT_DIR / f"{name}_node.log")
    receiver = sender = None
    try:
        receiver = _Child(["-m", "bench.node_driver", "receive"], env)
        sender_args = ["--node-pid", str(node.process.pid), "--pairs", str(pairs), "--drain-s", str(drain_s)]
        sender = _Child(["-m", "bench.node_driver", "send", *sender_args, "--rates", *map(str, rates)], env)
        for child in (receiver, sender):
            line = child.read_line(_READY_TIMEOUT_S)
            if line != "ready":
                raise RuntimeError(f"{name}: driver not ready: {line}")
        sender.write_line("go")
        sent = json.loads(sender.read_line(_READY_TIMEOUT_S + len(rates) * (pairs / min(rates) + drain_s + 5)))
        receiver.close_stdin()
        received = json.loads(receiver.read_line(_READY_TIMEOUT_S))
    finally:
        for child in (sender, receiver, node):
            if child is not None:
                child.stop()
    arrivals = dict(zip(received["stamps_ns"], received["received_ns"], strict=True))
    return [_summarise(name, segment, arrivals) for segment in sent]


def _summarise(name: str, segment: dict, arrivals: dict[int, int]) -> RateResult:
    stamps, published = segment["stamps_ns"], segment["published_ns"]
    latencies = [(arrivals[s] - p) * 1e-6 for s, p in zip(stamps, published, strict=True) if s in arrivals]
    span_s = (published[-1] - published[0]) * 1e-9
    return RateResult(
        node=name,
        rate_hz=segment["rate_hz"],
        sent=len(stamps),
        sent_rate_hz=(len(stamps) - 1) / span_s if span_s > 0 else float("nan"),
        delivered=len(latencies),
        latency_ms=tuple(percentiles(latencies, (50, 99))),  # type: ignore[arg-type]
        cpu_share=segment["node_cpu_s"] / segment["send_s"],
        cpu_us_per_pair=segment["node_cpu_s"] / len(stamps) * 1e6,
        driver_cpu_share=segment["driver_cpu_s"] / segment["send_s"],
    )


def callback_costs(quick: bool = False, domain: int | None = None) -> dict[str, dict]:
    """The nodes' callbacks alone, in a subprocess (``python -m bench.node_driver callbacks``)."""
    env = child_env(domain_id() if domain is None else domain)
    pairs = "1000" if quick else "5000"
    args = [sys.executable, "-m", "bench.node_driver", "callbacks", "--pairs", pairs]
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, check=False, timeout=300)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def print_callbacks(costs: dict[str, dict], results: Sequence[RateResult]) -> None:
    """The callbacks-alone table, beside each node's CPU per pair over DDS at 1 kHz."""
    over_dds = {r.node: r.cpu_us_per_pair for r in results if r.rate_hz == 1000.0}
    print("\nthe nodes' tactile callbacks alone (in-process: no executor, no DDS delivery), 1 kHz messages; stages:")
    print("messages = conversions and message classes (in and out), pipeline = core (pairing, filters, kinematics),")
    print("publish = rclpy's publish, encode = OutputEncoder, node = the node's own callback code, clock, logging")
    rows = []
    for name, cost in costs.items():
        if "error" in cost:
            rows.append((name, "-", "-", f"skipped: {cost['error']}"))
            continue
        dds = over_dds.get(name)
        stages = [(stage.split(" (")[0], share) for stage, share in cost["stages"] if share >= 0.005]
        shares = ", ".join(f"{stage} {100 * share:.0f}%" for stage, share in stages)
        rows.append((name, f"{cost['us_per_pair']:.0f}", "-" if dds is None else f"{dds:.0f}", shares))
    print_table(("node", "callbacks us/pair", "over DDS us/pair", "where the callbacks' time goes"), rows)
    sys.stdout.flush()


def run(quick: bool = False, domain: int | None = None, what_if: bool = False, repeat: int = 1) -> list[RateResult]:
    """Both nodes (and the what-ifs) at every rate, one after the other (the machine's cores are shared).

    With ``repeat`` > 1 the whole set runs that many times and each (node, rate) keeps its best
    repetition (most delivered, then lowest median latency): on a shared machine the others' load
    only ever makes a run worse.
    """
    pairs, drain_s = (QUICK_PAIRS, 0.3) if quick else (PAIRS, 1.0)
    domain = domain_id() if domain is None else domain
    best: dict[tuple[str, float], RateResult] = {}
    for _ in range(repeat):
        for name in [*NODES, *(WHAT_IF if what_if else ())]:
            for result in _run_node(name, RATES_HZ, pairs, drain_s, domain):
                key = (result.node, result.rate_hz)
                if key not in best or _rank(result) < _rank(best[key]):
                    best[key] = result
    return sorted(best.values(), key=lambda r: _order((r.node, r.rate_hz)))


def _rank(result: RateResult) -> tuple[float, float]:
    median = result.latency_ms[0]
    return -result.delivered, median if np.isfinite(median) else float("inf")


def print_results(results: Sequence[RateResult], command: str) -> None:
    """The per-node table, the estimator/relay ratios and the verdict on the target."""
    print(HEADER)
    print(f"command: {command}")
    pairs = results[0].sent if results else 0
    print(f"{pairs} pairs per rate; latency = output receipt - publish of the pair's 2nd message; CPU of the node")
    print("sent Hz: the rate the sender achieved; CPU %: node CPU time / sending time (100 = one core)")
    rows = [
        (
            r.node,
            f"{r.rate_hz:g}",
            f"{r.sent_rate_hz:.0f}",
            f"{r.delivered}/{r.sent}",
            f"{r.latency_ms[0]:.3f}",
            f"{r.latency_ms[1]:.3f}",
            f"{100 * r.cpu_share:.0f}",
            f"{r.cpu_us_per_pair:.0f}",
            f"{100 * r.driver_cpu_share:.0f}",
        )
        for r in results
    ]
    headers = ("node", "rate Hz", "sent Hz", "delivered", "lat med ms", "lat p99 ms", "CPU %", "CPU us/pair")
    print_table((*headers, "sender CPU %"), rows)
    print()
    headers = ("node / relay", "rate Hz", "delivered node/relay", "lat med x", "lat p99 x", "CPU/pair x", "target")
    print_table(headers, _ratios(results))
    sys.stdout.flush()


def _ratios(results: Sequence[RateResult]) -> list[tuple[str, ...]]:
    by = {(r.node, r.rate_hz): r for r in results}
    rows = []
    for name, rate in sorted({(r.node, r.rate_hz) for r in results if r.node != "relay"}, key=_order):
        relay, est = by.get(("relay", rate)), by.get((name, rate))
        if relay is None or est is None:
            continue
        lat = est.latency_ms[0] / relay.latency_ms[0]
        if not relay.sustained:
            verdict = "n/a (relay does not sustain it)"
        elif est.complete and lat <= _LATENCY_TARGET:
            verdict = "met"
        else:
            verdict = "missed: " + ("drops" if not est.complete else f"latency > {_LATENCY_TARGET}x")
        rows.append(
            (
                name,
                f"{rate:g}",
                f"{est.delivered / est.sent:.3f} / {relay.delivered / relay.sent:.3f}",
                f"{lat:.2f}",
                f"{est.latency_ms[1] / relay.latency_ms[1]:.2f}",
                f"{est.cpu_us_per_pair / relay.cpu_us_per_pair:.2f}",
                verdict,
            )
        )
    return rows


def _order(key: tuple[str, float]) -> tuple[int, float]:
    names = [*NODES, *WHAT_IF]
    return names.index(key[0]), key[1]


def main(argv: Sequence[str] | None = None) -> int:
    """Run part 1 alone."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_PAIRS} pairs per rate instead of {PAIRS}")
    parser.add_argument("--what-if", action="store_true", help=f"also: {', '.join(WHAT_IF)} (see bench/*_node.py)")
    parser.add_argument("--repeat", type=int, default=1, help="run everything N times, keep each best (default 1)")
    args = parser.parse_args(argv)
    start = time.monotonic()
    results = run(args.quick, what_if=args.what_if, repeat=args.repeat)
    print_results(results, "python -m bench.bench_node " + " ".join(sys.argv[1:] if argv is None else argv))
    print_callbacks(callback_costs(args.quick), results)
    print(f"({time.monotonic() - start:.0f} s)")
    return 0 if np.isfinite([r.latency_ms[0] for r in results]).all() else 1


if __name__ == "__main__":
    raise SystemExit(main())
