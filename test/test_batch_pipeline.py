"""The core's batch paths against their one-by-one twins, bit for bit.

``ApproximateTimePairer.add_run``, ``AngleFilter.update_batch`` and ``EstimatorPipeline.add_angles``
must give exactly what ``add``, ``update`` and ``add_angle`` give message by message -- states,
statuses, samples and every counter -- on streams with jitter, gaps, duplicates, NaN, outliers,
missing messages and time jumps (the cases where the fast paths must step aside).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.core.differentiation import AngleFilter, FilterConfig, UpdateStatus, online
from kinematic_estimator.core.differentiation.kernels import PREDICT_MEAN
from kinematic_estimator.core.differentiation.model import taylor_coefficients
from kinematic_estimator.core.pairing import ApproximateTimePairer
from kinematic_estimator.core.pipeline import EstimatorPipeline, FilteredBatch, Side
from kinematic_estimator.core.samples import propagate

SAMPLES = 6000  # enough for the covariance to reach its fixed point (about 1300 samples at 1 kHz)


def _stream(seed: int, *, jitter_ns=0, gaps=False, bad=False, dt_ns=1_000_000, rate=False, jump=False, wrap=False):
    """Interleaved right/left messages in stamp order: (sides, stamps, angles, rates, has_rate)."""
    rng = np.random.default_rng(seed)
    k = np.arange(SAMPLES)
    stamps = np.repeat((1_000_000_000 + k * dt_ns)[:, None], 2, axis=1)
    if jitter_ns:
        stamps = stamps + rng.integers(-jitter_ns, jitter_ns, stamps.shape)
    if gaps:
        stamps[SAMPLES // 2 :] += 300_000_000  # longer than gap_s: the filters restart
    if jump:
        stamps[3 * SAMPLES // 4 :] -= 2_000_000_000  # backwards beyond the time-jump threshold: a reset
    t = k * dt_ns * 1e-9
    theta = np.stack((2.0 + 0.3 * np.sin(2.0 * t), 1.1 + 0.2 * np.cos(1.5 * t)), axis=1)
    theta = theta + rng.normal(0.0, 1e-3, theta.shape)
    if wrap:  # a sensor that reports (-pi, pi] while the contact rolls through pi
        theta = theta + np.array([1.0, 2.1])
        theta = theta - 2 * np.pi * np.ceil((theta - np.pi) / (2 * np.pi))
    order = np.argsort(stamps, axis=1, kind="stable")
    rows = np.arange(SAMPLES)[:, None]
    sides = order.ravel()
    out_stamps, angles = stamps[rows, order].ravel(), theta[rows, order].ravel()
    rates = np.full(angles.size, 0.1)
    has_rate = np.full(angles.size, rate)
    if bad:
        picks = rng.choice(np.arange(10, angles.size), 60, replace=False)
        angles[picks[:10]] = np.nan  # rejected as nonfinite
        out_stamps[picks[10:20]] = out_stamps[picks[10:20] - 2]  # duplicates / out of order
        angles[picks[20:30]] += 2.0  # outliers: the gate rejects them, five in a row restart
        angles[picks[30] : picks[30] + 12] += 1.0
        rates[picks[40:45]] = np.inf
        keep = np.ones(angles.size, dtype=bool)
        keep[picks[45:]] = False  # lost messages: unpaired ones
        return sides[keep], out_stamps[keep], angles[keep], rates[keep], has_rate[keep]
    return sides, out_stamps, angles, rates, has_rate


CASES = {
    "regular": {},
    "measured rate": {"rate": True},
    "jitter": {"jitter_ns": 300_000},
    "gaps": {"gaps": True},
    "bad input": {"bad": True, "rate": True},
    "100 Hz": {"dt_ns": 10_000_000},
    "time jump": {"jump": True},
    "wrapping at pi": {"wrap": True},
    "everything": {"bad": True, "gaps": True, "jitter_ns": 100_000, "jump": True},
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("model", ["constant_jerk", "constant_acceleration"])
def test_update_batch_is_update_bit_for_bit(case: str, model: str, monkeypatch: pytest.MonkeyPatch) -> None:
    steady = _count_steady(monkeypatch)
    sides, stamps, angles, rates, has_rate = _stream(1, **CASES[case])
    mine = sides == 0
    t, y = stamps[mine].tolist(), angles[mine].tolist()
    r = [float(v) if h else None for v, h in zip(rates[mine], has_rate[mine], strict=True)]
    config = FilterConfig(model=model)
    one, batch = AngleFilter(config), AngleFilter(config)
    expected_status, expected_x, expected_last = [], [], []
    for i in range(len(t)):
        expected_status.append(one.update(t[i], y[i], r[i]))
        expected_x.append(one.state_at(one.last_stamp_ns) if one.last_stamp_ns is not None else np.full(3, np.nan))
        expected_last.append(one.last_stamp_ns)
    statuses, states, lasts = [], [], []
    for start in range(0, len(t), 1000):  # in pieces: the state carries over
        part = slice(start, start + 1000)
        update = batch.update_batch(t[part], y[part], r[part])
        statuses += update.statuses
        states.append(update.states)
        lasts.append(update.last_stamps_ns)
        assert update.restarts == [k for k, s in enumerate(update.statuses) if s is UpdateStatus.REINITIALISED]
    assert statuses == expected_status
    assert np.concatenate(lasts).tolist() == expected_last
    np.testing.assert_array_equal(np.concatenate(states)[:, :3], np.array(expected_x))
    assert batch.counters == one.counters and batch.noise_rad == one.noise_rad
    probe = t[-1] + 1_234_567
    np.testing.assert_array_equal(batch.state_at(probe), one.state_at(probe))
    if case in ("regular", "measured rate", "gaps"):  # the fast path did the work
        assert steady[0] > len(t) // 2


def _count_steady(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Count the samples the steady loops take."""
    taken = [0]
    loops = dict(online.STEADY_RUN)

    def counting(order: int):
        def run(gains, x, angles, rates, start, stop, states):
            stop, x = loops[order](gains, x, angles, rates, start, stop, states)
            taken[0] += stop - start
            return stop, x

        return run

    monkeypatch.setattr(online, "STEADY_RUN", {order: counting(order) for order in loops})
    return taken


def test_propagate_is_state_at() -> None:
    rng = np.random.default_rng(2)
    f = AngleFilter(FilterConfig())
    for k in range(300):
        f.update(1_000_000_000 + k * 1_000_000, 0.3 * np.sin(k * 0.01) + rng.normal(0, 1e-3))
    last = f.last_stamp_ns
    ahead = rng.integers(0, 2_000_000, 500)
    ahead[:5] = 0
    full = np.repeat(np.array(f.state_at(last))[None], 500, axis=0)  # angle, rate, accel of the state
    states = np.concatenate((full, np.zeros((500, 1))), axis=1)
    states[:, 3] = 7.5  # a jerk, so that every Taylor term counts
    expected = []
    for dt in ahead.tolist():
        x = tuple(states[0].tolist())
        expected.append(x[:3] if dt == 0 else PREDICT_MEAN[4](x, taylor_coefficients(dt * 1e-9, 4))[:3])
    np.testing.assert_array_equal(propagate(states, ahead), np.array(expected))


@pytest.mark.parametrize("seed", range(6))
def test_add_run_is_add_one_by_one(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 400
    stamps = np.cumsum(rng.integers(1, 3_000_000, n))
    sides = rng.integers(0, 2, n)
    if seed % 2:
        sides[::2], sides[1::2] = 0, 1  # mostly alternating, with runs broken below
        stamps[1::2] = stamps[::2] + rng.integers(-1_500_000, 1_500_000, n // 2)
        sides[rng.integers(0, n, 10)] ^= 1
    one, fast = ApproximateTimePairer(20, 2_000_000), ApproximateTimePairer(20, 2_000_000)
    expected = [p for i in range(n) for p in one.add(Side(int(sides[i])), int(stamps[i]), i)[0]]
    got, i = [], 0
    while i < n:
        taken = fast.add_run(sides[i:], stamps[i:], lambda k, i=i: i + k)
        got += [(i + 2 * k, i + 2 * k + 1) for k in range(taken // 2)]
        for pair in (
            fast.add(Side(int(sides[i + taken])), int(stamps[i + taken]), i + taken)[0] if i + taken < n else []
        ):
            got.append((pair.right, pair.left) if pair.right < pair.left else (pair.left, pair.right))
        i += taken + 1
    assert got == [(min(p.right, p.left), max(p.right, p.left)) for p in expected]
    assert fast.counters == one.counters and fast.pending() == one.pending()


@pytest.mark.parametrize("case", CASES)
def test_add_angles_is_add_angle_bit_for_bit(case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    runs = [0]
    add_run = ApproximateTimePairer.add_run

    def counting(self, sides, stamps, item):
        taken = add_run(self, sides, stamps, item)
        runs[0] += taken
        return taken

    monkeypatch.setattr(ApproximateTimePairer, "add_run", counting)
    sides, stamps, angles, rates, has_rate = _stream(3, **CASES[case])
    config = estimator_config(default_values())
    one, batch = EstimatorPipeline(config), EstimatorPipeline(config)
    samples = []
    for i in range(stamps.size):
        rate = float(rates[i]) if has_rate[i] else None
        samples += one.add_angle(Side(int(sides[i])), int(stamps[i]), float(angles[i]), rate)[1]
    parts = [
        batch.add_angles(
            sides[k : k + 777], stamps[k : k + 777], angles[k : k + 777], rates[k : k + 777], has_rate[k : k + 777]
        )
        for k in range(0, stamps.size, 777)
    ]
    got, expected = FilteredBatch.concatenate(parts), FilteredBatch.from_samples(samples)
    assert len(got) == len(expected) > SAMPLES // 2
    for name in FilteredBatch.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    assert dataclasses.asdict(batch.counters) == dataclasses.asdict(one.counters)
    assert batch.pairing_counters == one.pairing_counters
    solved = batch.solve_batch(got)
    reference = one.solve(samples)
    for name in vars(solved):
        np.testing.assert_array_equal(getattr(solved, name), np.array([getattr(e.solution, name) for e in reference]))
    assert batch.counters.flagged == one.counters.flagged
    references = [p.sliding_reference for p in (batch, one)]
    assert (references[0] is None) == (references[1] is None)
    if references[0] is not None:
        np.testing.assert_array_equal(np.concatenate(references[0]), np.concatenate(references[1]))
    assert runs[0] > stamps.size * (0.9 if case in ("regular", "jitter", "100 Hz") else 0.5)  # mostly fast
