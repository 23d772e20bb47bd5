"""The offline smoother in bounded memory (smooth_blocks) and with a process noise per interval.

* Blocked by checkpointing equals the whole-record smoother to 1e-9 on a long record (jitter,
  gaps, measured rates, a regular stretch that reaches steady state), whatever the block size.
* A per-interval q equal everywhere is the single q bit for bit; one that changes along the record
  matches a textbook Kalman filter + RTS with that Q per interval (the self-tuning's interface).
* Memory: the smoother's peak allocation does not grow with the record (tracemalloc).
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from kinematic_estimator.core.differentiation import (
    FilterConfig,
    process_noise,
    smooth_rts,
    smoother,
    transition_matrix,
)
from kinematic_estimator.core.differentiation.model import process_noise_density
from kinematic_estimator.core.differentiation.smoother import smooth_blocks


def _long_record(seed: int, size: int = 80_000):
    """Stamps (1 kHz, a jittered middle third, two gaps), noisy angles, rates."""
    rng = np.random.default_rng(seed)
    dt = np.full(size - 1, 1_000_000)
    dt[size // 3 : 2 * size // 3] += rng.integers(-200_000, 200_000, 2 * size // 3 - size // 3)
    dt[[size // 5, 4 * size // 5]] = 250_000_000  # gaps > gap_s: independent segments
    stamps = np.concatenate(([10**9], 10**9 + np.cumsum(dt)))
    t = (stamps - stamps[0]) * 1e-9
    angles = 0.3 * np.sin(2.1 * t) + 0.1 * np.sin(7.0 * t) + rng.normal(0.0, 1e-3, size)
    rates = 0.63 * np.cos(2.1 * t) + 0.7 * np.cos(7.0 * t) + rng.normal(0.0, 1e-2, size)
    return stamps, angles, rates


def _collected(pieces) -> np.ndarray:
    pieces = sorted(pieces, key=lambda piece: piece[0])
    assert [first for first, _ in pieces] == np.cumsum([0] + [p.shape[0] for _, p in pieces[:-1]]).tolist()
    return np.concatenate([states for _, states in pieces])


@pytest.mark.parametrize("with_rate", [False, True])
def test_blocked_smoother_equals_the_whole_record_to_1e9(with_rate: bool) -> None:
    stamps, angles, rates = _long_record(1)
    rates = rates if with_rate else None
    whole = smooth_rts(stamps, angles, FilterConfig(), rates)
    scale = np.abs(whole).max(axis=0)
    for block in (997, 4096, 30_000):
        blocked = _collected(smooth_blocks(stamps, angles, FilterConfig(), rates, block=block))
        assert np.abs(blocked - whole).max(axis=0).tolist() <= (1e-9 * scale).tolist(), block
    pieces = list(smooth_blocks(stamps, angles, FilterConfig(), rates, block=4096))
    assert pieces[0][0] > pieces[-1][0] == 0  # the last piece comes first


def test_a_constant_q_per_interval_is_the_single_q_bit_for_bit() -> None:
    stamps, angles, _ = _long_record(2, 30_000)
    config = FilterConfig(bandwidth_hz=4.0)
    q = process_noise_density(config.noise_rad, 1e-3, config.bandwidth_hz, config.order)
    single = smooth_rts(stamps, angles, config)
    np.testing.assert_array_equal(smooth_rts(stamps, angles, config, process_noise=q), single)
    np.testing.assert_array_equal(smooth_rts(stamps, angles, config, process_noise=np.full(29_999, q)), single)
    asked = []

    def blockwise(start: int, stop: int) -> np.ndarray:
        asked.append((start, stop))
        return np.full(stop - start, q)

    np.testing.assert_array_equal(smooth_rts(stamps, angles, config, process_noise=blockwise), single)
    assert len(asked) > 2 and all(stop > start for start, stop in asked)
    with pytest.raises(ValueError, match="process noise"):
        smooth_rts(stamps, angles, config, process_noise=np.full(29_999, -1.0))


def _textbook(stamps, angles, config: FilterConfig, q: np.ndarray) -> np.ndarray:
    """Kalman filter and RTS (covariance form) with Q_k = Q(dt_k, q_k), from the smoother's initial state."""
    n = config.order
    x = np.zeros(n)
    x[0] = angles[0]
    p = np.diag([config.noise_rad**2, 10.0**2, 1e3**2, 1e5**2][:n])
    r = config.noise_rad**2
    xf, pf, xp, pp, fs = [x], [p], [None], [None], [None]
    for k in range(1, len(angles)):
        dt = (stamps[k] - stamps[k - 1]) * 1e-9
        f = transition_matrix(dt, n)
        xm, pm = f @ x, f @ p @ f.T + process_noise(dt, n, q[k - 1])
        gain = pm[:, 0] / (pm[0, 0] + r)
        x, p = xm + gain * (angles[k] - xm[0]), pm - np.outer(gain, pm[0])
        xf.append(x), pf.append(p), xp.append(xm), pp.append(pm), fs.append(f)
    xs = [None] * len(angles)
    xs[-1] = xf[-1]
    for k in range(len(angles) - 2, -1, -1):
        c = pf[k] @ fs[k + 1].T @ np.linalg.inv(pp[k + 1])
        xs[k] = xf[k] + c @ (xs[k + 1] - xp[k + 1])
    return np.array(xs)[:, :3]


@pytest.mark.parametrize("model", ["constant_acceleration", "constant_jerk"])
def test_a_q_that_changes_along_the_record_is_textbook_rts_with_that_q(model: str) -> None:
    stamps = 10**9 + np.arange(600, dtype=np.int64) * 1_000_000
    t = np.arange(600) * 1e-3
    angles = 0.2 * np.sin(3.0 * t) + np.random.default_rng(4).normal(0.0, 1e-3, 600)
    config = FilterConfig(model=model)
    bandwidth = np.where(t[1:] < 0.3, 2.0, 15.0)  # a still start, then a fast move: q jumps
    q = np.array([process_noise_density(config.noise_rad, 1e-3, b, config.order) for b in bandwidth])
    got = smooth_rts(stamps, angles, config, process_noise=q)
    np.testing.assert_allclose(got, _textbook(stamps, angles, config, q), rtol=1e-7, atol=1e-8)
    blocked = _collected(smooth_blocks(stamps, angles, config, process_noise=q, block=77))
    np.testing.assert_allclose(blocked, got, rtol=1e-9, atol=1e-12)


def test_kept_covariances_spilled_to_a_file_give_the_same_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    """Irregular stamps: the forward pass keeps the costly covariances for the backward one, in
    memory or (beyond its budget) in a temporary file: bit for bit what recomputing them gives."""
    stamps, angles, rates = _long_record(3, 20_000)
    stamps = stamps + np.random.default_rng(3).integers(-100_000, 100_000, stamps.size)  # jitter all along
    held = _collected(smooth_blocks(stamps, angles, FilterConfig(), rates, block=3000))
    monkeypatch.setattr(smoother, "KEEP_IN_MEMORY", 0)
    np.testing.assert_array_equal(_collected(smooth_blocks(stamps, angles, FilterConfig(), rates, block=3000)), held)
    monkeypatch.setattr(smoother, "KEEP_AFTER_STEPS", 10**9)  # recomputed in the backward pass
    np.testing.assert_array_equal(_collected(smooth_blocks(stamps, angles, FilterConfig(), rates, block=3000)), held)


def test_memory_does_not_grow_with_the_record() -> None:
    peaks = []
    for size in (20_000, 160_000):
        stamps = 10**9 + np.arange(size, dtype=np.int64) * 1_000_000  # regular: the tables are the cost
        angles = np.sin(np.arange(size) * 1e-3) + np.random.default_rng(5).normal(0.0, 1e-3, size)
        tracemalloc.start()
        inputs = tracemalloc.get_traced_memory()[0]
        for _first, _states in smooth_blocks(stamps, angles, FilterConfig(), block=4096):
            pass
        peaks.append(tracemalloc.get_traced_memory()[1] - inputs)
        tracemalloc.stop()
    # What grows is the checked copies of the inputs and their intervals (about 40 bytes a sample);
    # the blocks' tables (about 1 KiB an interval) do not.
    assert (peaks[1] - peaks[0]) / 140_000 < 48, peaks
