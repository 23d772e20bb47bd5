"""Accuracy and speed of :mod:`kinematic_estimator.core.differentiation`.

Accuracy: on ``theta = 0.3 + 0.2 sin(2 pi 0.5 t) + 0.1 sin(2 pi 1.3 t)`` (rad) with seeded white
noise, 10 s at 100 Hz and 1 kHz, the RMS error of rate (rad/s) and acceleration (rad/s^2)
against the analytic truth over 1 s <= t <= 9.9 s (the first second is the start-up
transient), for: 3-point finite differences, the causal filter, 20 ms and 50 ms fixed lag, and
the RTS smoother -- each at its default tuning, and beside it the same family tuned against the
truth (grid search over bandwidth and model; for finite differences over the stencil span), the
rate and the acceleration tuned separately.

Speed: samples/s of ``AngleFilter.update`` (angle only, and with a measured rate), of
``state_at`` 50 ms behind the newest sample (fixed lag 50 ms at 1 kHz: 50-sample window), and of
``smooth_rts`` on regular and jittered stamps.

Run from the repository root::

    python -m bench.bench_differentiation            # noise 1e-3, full grids (~1 min)
    python -m bench.bench_differentiation --quick    # smoke run (a few seconds)
    python -m bench.bench_differentiation --noise 1e-4 1e-3 1e-2
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from bench.common import per_second
from kinematic_estimator.core.differentiation import (
    MODELS,
    AngleFilter,
    FilterConfig,
    finite_difference,
    make_angle_filter,
    smooth_record,
    smooth_rts,
)

__all__ = [
    "BANDWIDTHS_HZ",
    "FAMILIES",
    "QUICK_BANDWIDTHS_HZ",
    "SPANS",
    "best",
    "family",
    "main",
    "make_record",
    "reference_signal",
    "run_causal",
    "run_fixed_lag",
]

BANDWIDTHS_HZ = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)
QUICK_BANDWIDTHS_HZ = (3.0, 6.0, 12.0)
SPANS = (1, 2, 3, 4, 6, 8, 11, 16, 22, 32, 45, 64, 90)
DURATION_S = 10.0
SKIP_S = 1.0  # start-up transient left out of the RMS
TAIL_S = 0.1  # end left out of the RMS (the lagged outputs stop fixed_lag_s before the end)

_SHORT = {"constant_acceleration": "CA", "constant_jerk": "CJ"}

Estimator = Callable[[NDArray[np.int64], NDArray[np.float64], FilterConfig], NDArray[np.float64]]


def reference_signal(t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Analytic ``[theta, rate, accel]`` (N, 3) of the reference motion at times t_s (N,), s."""
    w1, w2 = 2 * math.pi * 0.5, 2 * math.pi * 1.3
    theta = 0.3 + 0.2 * np.sin(w1 * t_s) + 0.1 * np.sin(w2 * t_s)
    rate = 0.2 * w1 * np.cos(w1 * t_s) + 0.1 * w2 * np.cos(w2 * t_s)
    accel = -0.2 * w1**2 * np.sin(w1 * t_s) - 0.1 * w2**2 * np.sin(w2 * t_s)
    return np.stack((theta, rate, accel), axis=1)


def make_record(
    rate_hz: float, noise_rad: float, duration_s: float = DURATION_S, seed: int = 42
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """(stamps (N,) ns, noisy angles (N,) rad, truth (N, 3)) sampled regularly at rate_hz."""
    n = round(duration_s * rate_hz)
    stamps = np.arange(n, dtype=np.int64) * round(1e9 / rate_hz)
    truth = reference_signal(stamps * 1e-9)
    angles = truth[:, 0] + np.random.default_rng(seed).normal(0.0, noise_rad, n)
    return stamps, angles, truth


def run_causal(stamps: NDArray[np.int64], angles: NDArray[np.float64], config: FilterConfig) -> NDArray[np.float64]:
    """Causal filter output at each sample's stamp right after its update, (N, 3)."""
    f = make_angle_filter(replace(config, fixed_lag_s=0.0))
    out = np.empty((stamps.size, 3))
    for k, (stamp, angle) in enumerate(zip(stamps.tolist(), angles.tolist(), strict=True)):
        f.update(stamp, angle)
        out[k] = f.state_at(stamp)
    return out


def run_fixed_lag(stamps: NDArray[np.int64], angles: NDArray[np.float64], config: FilterConfig) -> NDArray[np.float64]:
    """Fixed-lag output, (N, 3): each sample's state smoothed with as many later samples as the lag
    allows -- read after the last update whose stamp is at most fixed_lag_s past it (on regular
    stamps with a lag of whole periods: exactly fixed_lag_s past it; on jittered ones the next
    sample would push it out of the lag window).

    Samples never that far behind the newest one (the last fixed_lag_s) stay NaN.
    """
    f = make_angle_filter(config)
    lag_ns = round(config.fixed_lag_s * 1e9)
    out = np.full((stamps.size, 3), np.nan)
    times = stamps.tolist()
    pending = 0
    for i, (stamp, angle) in enumerate(zip(times, angles.tolist(), strict=True)):
        f.update(stamp, angle)
        following = times[i + 1] if i + 1 < len(times) else stamp + 1  # the last: what is lag_s past it
        while times[pending] < following - lag_ns:
            if times[pending] >= stamp - lag_ns:
                out[pending] = f.state_at(times[pending])
            pending += 1
    return out


def _rms(estimate: NDArray[np.float64], truth: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """RMS error of [rate, accel] over the masked samples, shape (2,)."""
    return np.sqrt(np.mean((estimate[mask, 1:] - truth[mask, 1:]) ** 2, axis=0))


def family(name: str) -> tuple[Estimator, float]:
    """(estimator, fixed lag) of a filter family, one of :data:`FAMILIES`.

    The estimator maps (stamps (N,) ns, angles (N,) rad, config) to ``[angle, rate, accel]`` (N, 3);
    the config's ``fixed_lag_s`` must be the lag returned here.
    """
    lags = {"causal filter": 0.0, "fixed lag 20 ms": 0.02, "fixed lag 50 ms": 0.05}
    if name == "RTS smoother":
        return (lambda t, y, c: smooth_record(t, y, c)[0]), 0.0
    lag = lags[name]
    return (run_causal if lag == 0.0 else run_fixed_lag), lag


FAMILIES = ("causal filter", "fixed lag 20 ms", "fixed lag 50 ms", "RTS smoother")


def _accuracy_rows(
    rate_hz: float, noise_rad: float, duration_s: float, bandwidths: Sequence[float], models: Sequence[str]
) -> list[tuple[str, NDArray[np.float64], list[tuple[float, str]]]]:
    """(method, default [rate, accel] errors, tuned [(error, setting)] for rate and accel) per method."""
    stamps, angles, truth = make_record(rate_hz, noise_rad, duration_s)
    t = stamps * 1e-9
    mask = (t >= SKIP_S) & (t <= t[-1] - TAIL_S)
    fd = {span: _rms(finite_difference(stamps, angles, span), truth, mask) for span in SPANS}
    rows = [("finite difference", fd[1], best({f"span {s}": e for s, e in fd.items()}))]
    for name in FAMILIES:
        estimator, lag = family(name)
        base = FilterConfig(noise_rad=noise_rad, fixed_lag_s=lag)
        default = _rms(estimator(stamps, angles, base), truth, mask)
        grid = {
            f"{_SHORT[model]} {bw:g} Hz": _rms(
                estimator(stamps, angles, replace(base, model=model, bandwidth_hz=bw)), truth, mask
            )
            for model in models
            for bw in bandwidths
        }
        rows.append((name, default, best(grid)))
    return rows


def best(grid: dict[str, NDArray[np.float64]]) -> list[tuple[float, str]]:
    """Per column of the errors (e.g. rate, accel), the lowest over the grid with its setting.

    Ties go to the setting that sorts first; NaN errors never win.
    """
    columns = len(next(iter(grid.values())))
    return [
        min((float(err[i]) if np.isfinite(err[i]) else math.inf, setting) for setting, err in grid.items())
        for i in range(columns)
    ]


def _print_accuracy(rate_hz: float, noise_rad: float, rows: list) -> None:
    print(f"\n{rate_hz:g} Hz, noise {noise_rad:g} rad: RMS error (rate rad/s, accel rad/s^2), default | tuned")
    print("  (finite difference tuned over the stencil span: central, so non-causal, delay span / rate)")
    header = (
        f"  {'method':18s} {'rate':>9s} {'accel':>9s} | {'rate':>9s} {'(setting)':16s} {'accel':>9s} {'(setting)':16s}"
    )
    print(header)
    print("  " + "-" * (len(header) - 2))
    for name, default, ((rate_err, rate_set), (acc_err, acc_set)) in rows:
        print(
            f"  {name:18s} {default[0]:9.2e} {default[1]:9.2e} | "
            f"{rate_err:9.2e} {'(' + rate_set + ')':16s} {acc_err:9.2e} {'(' + acc_set + ')':16s}"
        )


def _feeder(
    config: FilterConfig, times: list[int], values: list[float], rates: list[float] | None
) -> Callable[[], int]:
    """A function feeding the samples to a fresh filter, returning how many it fed."""

    def run() -> int:
        f = AngleFilter(config)
        for s, a, r in zip(times, values, rates or [None] * len(times), strict=True):
            f.update(s, a, r)
        return len(times)

    return run


def _speed_update(times: list[int], values: list[float], rates: list[float]) -> None:
    for label, cfg, with_rate in (
        ("update(), angle only", FilterConfig(), False),
        ("update(), angle + rate", FilterConfig(), True),
        ("update(), fixed lag 50 ms", FilterConfig(fixed_lag_s=0.05), False),
        ("update(), estimate_noise", FilterConfig(estimate_noise=True), False),
        ("update(), constant_acceleration", FilterConfig(model="constant_acceleration"), False),
    ):
        per_s = per_second(_feeder(cfg, times, values, rates if with_rate else None))
        print(f"  {label:34s} {per_s:12,.0f} samples/s  {1e6 / per_s:7.2f} us/sample")


def _speed_state_at(times: list[int], values: list[float], calls: int) -> None:
    lagged = AngleFilter(FilterConfig(fixed_lag_s=0.05))
    for s, a in zip(times, values, strict=True):
        lagged.update(s, a)

    def query(stamp: int) -> Callable[[], int]:
        def run() -> int:
            for _ in range(calls):
                lagged.state_at(stamp)
            return calls

        return run

    for label, offset in (("state_at(newest - 50 ms)", -50_000_000), ("state_at(newest + 0.3 ms)", 300_000)):
        per_s = per_second(query(times[-1] + offset))
        print(f"  {label:34s} {per_s:12,.0f} calls/s    {1e6 / per_s:7.2f} us/call")


def _speed_rts(size: int) -> None:
    rng = np.random.default_rng(1)
    for label, jitter in (("regular", 0), ("jittered +-10 %", 100_000)):
        t = np.arange(size, dtype=np.int64) * 1_000_000 + rng.integers(-jitter, jitter + 1, size)
        y = reference_signal(t * 1e-9)[:, 0] + rng.normal(0.0, 1e-3, size)
        per_s = per_second(lambda t=t, y=y: smooth_rts(t, y, FilterConfig()).shape[0], repeats=1)
        print(f"  smooth_rts, {size:,} samples, {label:15s} {per_s:10,.0f} samples/s  ({size / per_s:.2f} s)")


def _speed(quick: bool) -> None:
    """Print samples/s of update(), state_at() and smooth_rts() at 1 kHz."""
    n = 2_000 if quick else 20_000
    stamps, angles, truth = make_record(1000.0, 1e-3, n / 1000.0)
    print("\nspeed (1 kHz stamps, constant_jerk unless stated; best of 3; smooth_rts: one run)")
    _speed_update(stamps.tolist(), angles.tolist(), truth[:, 1].tolist())
    _speed_state_at(stamps.tolist(), angles.tolist(), 200 if quick else 2000)
    _speed_rts(100_000 if quick else 1_000_000)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: short records, coarse grid")
    parser.add_argument("--noise", type=float, nargs="+", default=[1e-3], help="noise std(s), rad")
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0], help="sampling rates, Hz")
    parser.add_argument("--no-speed", action="store_true", help="skip the speed measurements")
    args = parser.parse_args(argv)
    print("command: python -m bench.bench_differentiation " + " ".join(sys.argv[1:] if argv is None else argv))
    print(f"default: {FilterConfig()}")
    print(f"RMS over {SKIP_S:g} s <= t <= T - {TAIL_S:g} s; tuned: best over the grid, rate and accel separately")
    duration = 3.0 if args.quick else DURATION_S
    bandwidths = QUICK_BANDWIDTHS_HZ if args.quick else BANDWIDTHS_HZ
    models = MODELS[1:] if args.quick else MODELS
    for noise in args.noise:
        for rate_hz in args.rates:
            _print_accuracy(rate_hz, noise, _accuracy_rows(rate_hz, noise, duration, bandwidths, models))
    if not args.no_speed:
        _speed(args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
