"""Part 4: the self-tuning filters on motions whose speed changes, and what the adaptation costs.

Accuracy: on the motions of :mod:`bench.motions` (hold, transfer, hold; a 0.2-4 Hz chirp), one
contact, 10 s at 100 Hz and 1 kHz, angle noise 1e-4, 1e-3 and 1e-2 rad (and the 1 kHz chirp with
stamps jittered by +-20 % of the period), the RMS error of theta' and theta'' over
1 s <= t <= T - 0.1 s of each family of :data:`bench.bench_differentiation.FAMILIES` at the node's
defaults (``filter.model``, ``noise_rad`` and ``bandwidth_hz`` all ``auto``: nothing about the
sensor or the motion given), against the same family with a fixed model and bandwidth tuned
against the truth (grid over both models and 0.25-100 Hz, the true noise given; theta' and theta''
tuned separately: a bound no single fixed setting reaches). A ratio below 1 means the adaptation
beats every fixed tuning.

Cost: CPU time (``time.process_time``) per ``update`` + ``state_at`` of the auto filter against the
fixed one, causal and with a 50 ms lag, at 1 kHz; the node runs two per pair.

Run: ``python -m bench.bench_self_tuning [--quick]`` (or as part of ``python -m bench``).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from bench.bench_differentiation import FAMILIES, SKIP_S, TAIL_S, family
from bench.common import print_table
from bench.motions import MOTIONS, sample
from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.core.differentiation import MODELS, FilterConfig, make_angle_filter

__all__ = ["HEADER", "costs", "main", "print_costs", "print_results", "run"]

HEADER = "== 4. Self-tuning: the auto defaults against every fixed tuning, on changing motion =="
RATES_HZ = (100.0, 1000.0)
NOISES_RAD = (1e-4, 1e-3, 1e-2)
DURATION_S = 10.0
GRID_HZ = tuple(float(f"{b:.3g}") for b in np.geomspace(0.25, 100.0, 15))
QUICK_GRID_HZ = (1.0, 3.0, 10.0)
JITTERED = ("chirp 0.2-4 Hz", 1000.0, 0.2)  # (motion, rate, jitter as a fraction of the period)
_WITHIN = 1.2  # the target: within 1.2x of the truth-tuned figure


def _rms(estimate: NDArray[np.float64], truth: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """RMS error of [rate, accel] over the masked samples, (2,)."""
    return np.sqrt(np.nanmean((estimate[mask, 1:] - truth[mask, 1:]) ** 2, axis=0))


def _case(motion: str, rate_hz: float, noise_rad: float, jitter: float, quick: bool) -> tuple[str, ...]:
    duration = 6.0 if quick else DURATION_S
    stamps, angles, truth = sample(MOTIONS[motion], rate_hz, duration, noise_rad, jitter)
    t = (stamps - stamps[0]) * 1e-9
    mask = (t >= SKIP_S) & (t <= t[-1] - TAIL_S)
    defaults = estimator_config(default_values()).filter
    cells = []
    for name in FAMILIES:
        estimator, lag = family(name)
        auto = _rms(estimator(stamps, angles, replace(defaults, fixed_lag_s=lag)), truth, mask)
        tuned = np.full(2, np.inf)
        for model in MODELS[1:] if quick else MODELS:
            for bandwidth in QUICK_GRID_HZ if quick else GRID_HZ:
                if bandwidth > 0.4 * rate_hz:
                    continue
                config = FilterConfig(model=model, noise_rad=noise_rad, bandwidth_hz=bandwidth, fixed_lag_s=lag)
                tuned = np.minimum(tuned, _rms(estimator(stamps, angles, config), truth, mask))
        ratio = auto / tuned
        cells.append(f"{ratio[0]:.2f} / {ratio[1]:.2f}{'' if ratio.max() <= _WITHIN else ' (missed)'}")
    jittered = f", jitter +-{jitter:.0%}" if jitter else ""
    return (f"{motion}, {rate_hz:g} Hz, {noise_rad:g} rad{jittered}", *cells)


def run(quick: bool = False) -> list[tuple[str, ...]]:
    """One row per case: the auto default's ratio to truth-tuned [theta', theta''] per family."""
    if quick:
        return [_case("hold, transfer, hold", 100.0, 1e-3, 0.0, True)]
    rows = [_case(m, r, n, 0.0, False) for m in MOTIONS for r in RATES_HZ for n in NOISES_RAD]
    motion, rate_hz, jitter = JITTERED
    return rows + [_case(motion, rate_hz, n, jitter, False) for n in NOISES_RAD]


def print_results(rows: Sequence[tuple[str, ...]], command: str) -> None:
    """The accuracy table."""
    print(HEADER)
    print(f"command: {command}")
    print("ratio of the auto default's RMS error to the truth-tuned fixed family's, theta' / theta''")
    print(f"(rad/s, rad/s^2; over {SKIP_S:g} s <= t <= T - {TAIL_S:g} s; target <= {_WITHIN}, below 1: beats every")
    print("fixed tuning; the grid tunes theta' and theta'' separately)")
    print_table(("case", *FAMILIES), rows)
    sys.stdout.flush()


def _cpu_per_sample(config: FilterConfig, stamps: list[int], angles: list[float]) -> float:
    """CPU seconds per update + state_at (the newest sample, or fixed_lag_s behind it)."""
    angle_filter = make_angle_filter(config)  # the fixed AngleFilter for a fixed config
    lag_ns = round(config.fixed_lag_s * 1e9)
    start = time.process_time()
    for stamp, angle in zip(stamps, angles, strict=True):
        angle_filter.update(stamp, angle)
        angle_filter.state_at(stamp - lag_ns)
    return (time.process_time() - start) / len(stamps)


def costs(quick: bool = False) -> list[tuple[str, ...]]:
    """CPU per sample of the fixed and the auto filter, causal and with a 50 ms lag, at 1 kHz."""
    stamps, angles, _truth = sample(MOTIONS["chirp 0.2-4 Hz"], 1000.0, 2.0 if quick else 20.0, 1e-3)
    times, values = stamps.tolist(), angles.tolist()
    defaults = estimator_config(default_values()).filter
    fixed = FilterConfig(model="constant_jerk", noise_rad=1e-3, bandwidth_hz=6.0)
    rows = []
    for lag in (0.0, 0.05):
        base = _cpu_per_sample(replace(fixed, fixed_lag_s=lag), times, values)
        auto = _cpu_per_sample(replace(defaults, fixed_lag_s=lag), times, values)
        rows.append(
            (
                "causal" if lag == 0.0 else f"fixed lag {lag * 1e3:g} ms",
                f"{base * 1e6:.1f}",
                f"{auto * 1e6:.1f}",
                f"{2 * auto * 1e6:.1f}",
                f"{auto / base:.2f}",
            )
        )
    return rows


def print_costs(rows: Sequence[tuple[str, ...]]) -> None:
    """The cost table."""
    print("\ncost at 1 kHz (CPU us per sample, update + state_at; the node runs one filter per contact, two per pair)")
    print_table(("filter", "fixed CJ 6 Hz us", "auto us", "auto per pair us", "auto / fixed"), rows)
    sys.stdout.flush()


def main(argv: Sequence[str] | None = None) -> int:
    """Run part 4 alone."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one case, 6 s, coarse grid")
    args = parser.parse_args(argv)
    print_results(run(args.quick), "python -m bench.bench_self_tuning" + (" --quick" if args.quick else ""))
    print_costs(costs(args.quick))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
