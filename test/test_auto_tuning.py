"""The self-tuning filters (issue 10): steady-state algebra against independent references, the
adaptation on signals whose best tuning is known, and the configuration's ``auto`` values.

References: the exact plain-float Kalman filter (:class:`AngleFilter`, itself checked against a
textbook filter in test_differentiation) run to convergence; simulation of the filters' response;
true integrated-white-noise processes, whose process noise is the one to recover.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinematic_estimator.core.config import ParameterFileError, check_parameter, default_values, estimator_config
from kinematic_estimator.core.differentiation import (
    AUTO,
    AngleFilter,
    AutoAngleFilter,
    FilterConfig,
    make_angle_filter,
    process_noise,
    process_noise_density,
    smooth_record,
    smooth_rts,
    transition_matrix,
)
from kinematic_estimator.core.differentiation.steady_state import (
    fixed_lag_coefficients,
    steady_state,
    transfer_functions,
)

AUTO_CONFIG = FilterConfig(model=AUTO, bandwidth_hz=None, noise_rad=None)


def _stamps(count: int, rate_hz: float) -> np.ndarray:
    return 10**9 + np.round(np.arange(count) * 1e9 / rate_hz).astype(np.int64)


def _integrated_white_noise(order: int, rate_hz: float, q: float, noise: float, seconds: float, seed: int):
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    f, lower = transition_matrix(dt, order), np.linalg.cholesky(process_noise(dt, order, q))
    x = np.zeros(order)
    out = np.empty(round(seconds * rate_hz))
    for k in range(out.size):
        x = f @ x + lower @ rng.normal(size=order)
        out[k] = x[0]
    return out + rng.normal(0.0, noise, out.size)


# -- steady state ------------------------------------------------------------------------------


@pytest.mark.parametrize(("order", "bandwidth_hz", "rate_hz"), [(3, 2.0, 100.0), (4, 5.0, 1000.0), (4, 0.3, 1000.0)])
def test_steady_state_gain_is_the_converged_kalman_gain(order: int, bandwidth_hz: float, rate_hz: float) -> None:
    """The doubling solution equals the plain Kalman recursion run until it stops changing."""
    model = {3: "constant_acceleration", 4: "constant_jerk"}[order]
    reference = AngleFilter(FilterConfig(model=model, bandwidth_hz=bandwidth_hz, noise_rad=1.0, outlier_gate_sigma=0))
    stamps = _stamps(200_000 if bandwidth_hz < 1 else 20_000, rate_hz)
    for s in stamps.tolist():
        reference.update(s, 0.0)
    p = reference._p  # packed covariance after the update of the last sample (converged)
    design = steady_state([order], [bandwidth_hz], 1.0 / rate_hz)
    # the filtered covariance after an update is P_pred - K K^T s; its first column is K (R = 1)
    np.testing.assert_allclose(design.gain[0, :order], p[:order], rtol=1e-6)
    assert design.gain[0, 3:order].size == 0 or np.all(design.gain[0, order:] == 0.0)


def test_fixed_lag_coefficients_give_the_exact_fixed_lag_smoother() -> None:
    """Bryson-Frazier sums over a steady-state member's innovations = AngleFilter's fixed-lag pass."""
    rate_hz, lag = 1000.0, 40
    design = steady_state([4], [8.0], 1.0 / rate_hz)
    coefficients = fixed_lag_coefficients(design, lag)[0]
    cfg = FilterConfig(
        model="constant_jerk", bandwidth_hz=8.0, noise_rad=1.0, fixed_lag_s=lag / rate_hz, outlier_gate_sigma=0
    )
    reference = AngleFilter(cfg)
    rng = np.random.default_rng(1)
    stamps = _stamps(30_000, rate_hz)
    y = np.cumsum(np.cumsum(rng.normal(0, 1e-3, stamps.size)))
    f = transition_matrix(1.0 / rate_hz, 4)
    x = np.zeros(4)
    preds, innovations = [], []
    for s, v in zip(stamps.tolist(), y.tolist(), strict=True):
        reference.update(s, v)
        pred = f @ x
        nu = v - pred[0]
        x = pred + design.gain[0] * nu
        preds.append(pred)
        innovations.append(nu)
    k = stamps.size - 1 - lag  # long after start: the exact filter is at steady state too
    ours = preds[k] + coefficients.T @ np.array(innovations[k : k + lag + 1])
    np.testing.assert_allclose(ours[:3], reference.state_at(int(stamps[k])), rtol=1e-6, atol=1e-9)


def test_transfer_function_predicts_the_response_to_a_sinusoid() -> None:
    rate_hz, freq_hz = 1000.0, 3.0
    design = steady_state([4, 3], [6.0, 6.0], 1.0 / rate_hz)
    omega = np.array([math.tau * freq_hz / rate_hz])
    causal, smoothed = transfer_functions(design, omega)
    t = np.arange(20_000) / rate_hz
    y = np.sin(math.tau * freq_hz * t)
    for m, order in enumerate((4, 3)):
        f = transition_matrix(1.0 / rate_hz, 4)
        x = np.zeros(4)
        out = np.empty(t.size)
        for k in range(t.size):
            x = f @ x
            x += design.gain[m] * (y[k] - x[0])
            out[k] = x[1]  # the rate
        expected = np.abs(causal[m, 0, 1]) * np.sin(math.tau * freq_hz * t + np.angle(causal[m, 0, 1]))
        np.testing.assert_allclose(out[-2000:], expected[-2000:], atol=1e-6 * math.tau * freq_hz, err_msg=f"n={order}")
    assert abs(abs(smoothed[0, 0, 0]) - 1.0) < 1e-2 and abs(np.angle(smoothed[0, 0, 0])) < 1e-6  # zero phase


# -- the adaptation ------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    ("order", "rate_hz", "bandwidth_hz", "noise"),
    [(4, 1000.0, 5.0, 1e-3), (4, 100.0, 3.0, 1e-3), (4, 1000.0, 20.0, 1e-4), (3, 100.0, 4.0, 1e-2)],
)
def test_recovers_the_process_noise_of_an_integrated_white_noise(order, rate_hz, bandwidth_hz, noise) -> None:
    """On a true n-integrator driven by white noise of density q, the chosen q is within 20 % of q
    (geometric mean of the choice over the last two thirds of 30 s) and the model is right."""
    dt = 1.0 / rate_hz
    q = process_noise_density(noise, dt, bandwidth_hz, order)
    y = _integrated_white_noise(order, rate_hz, q, noise, 30.0, seed=3)
    angle_filter = make_angle_filter(AUTO_CONFIG)
    chosen = []
    for i, (s, v) in enumerate(zip(_stamps(y.size, rate_hz).tolist(), y.tolist(), strict=True)):
        angle_filter.update(s, v)
        if i > y.size // 3:
            chosen.append(angle_filter.tuning.bandwidth_hz)
    tuning = angle_filter.tuning
    assert tuning.model == {3: "constant_acceleration", 4: "constant_jerk"}[order]
    bandwidth = math.exp(float(np.mean(np.log(chosen))))
    assert process_noise_density(tuning.noise_rad, dt, bandwidth, order) == pytest.approx(q, rel=0.2)
    assert tuning.noise_rad == pytest.approx(noise, rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize(("rate_hz", "limit_samples"), [(100.0, 15), (1000.0, 150)])
def test_follows_a_step_in_motion_speed_within_a_bounded_number_of_samples(rate_hz, limit_samples) -> None:
    """Held still, then a 3 Hz motion: the chosen bandwidth is half-way (geometrically) to its new
    level within 15 samples at 100 Hz and 150 at 1 kHz (measured: 4-9 and 35-85)."""
    for noise in (1e-4, 1e-3, 1e-2):
        rng = np.random.default_rng(5)
        t = np.arange(round(10 * rate_hz)) / rate_hz
        y = 1.0 + np.where(t < 5.0, 0.0, 0.05 * np.sin(math.tau * 3.0 * (t - 5.0))) + rng.normal(0, noise, t.size)
        angle_filter = make_angle_filter(AUTO_CONFIG)
        chosen = np.empty(t.size)
        for i, (s, v) in enumerate(zip(_stamps(t.size, rate_hz).tolist(), y.tolist(), strict=True)):
            angle_filter.update(s, v)
            chosen[i] = angle_filter.tuning.bandwidth_hz
        before = np.median(chosen[round(3 * rate_hz) : round(5 * rate_hz)])
        after = np.median(chosen[round(7 * rate_hz) :])
        assert after > 20 * before
        start = round(5 * rate_hz)
        delay = int(np.argmax(chosen[start:] >= math.sqrt(before * after)))
        assert 0 < delay <= limit_samples, f"noise {noise}: {delay} samples"


@pytest.mark.slow
def test_auto_is_close_to_the_best_fixed_tuning_and_offline_to_the_best_smoother() -> None:
    """The paper's kind of motion at 100 Hz: the auto filter's rate and acceleration errors within
    1.3x of the best fixed CA/CJ bandwidth on a grid (truth-tuned), and the auto smoother's within
    1.3x of the best fixed smoother's."""
    rate_hz, noise = 100.0, 1e-3
    t = np.arange(1000) / rate_hz
    w1, w2 = math.tau * 0.5, math.tau * 1.3
    theta = 0.3 + 0.2 * np.sin(w1 * t) + 0.1 * np.sin(w2 * t)
    rate = 0.2 * w1 * np.cos(w1 * t) + 0.1 * w2 * np.cos(w2 * t)
    accel = -0.2 * w1**2 * np.sin(w1 * t) - 0.1 * w2**2 * np.sin(w2 * t)
    y = theta + np.random.default_rng(2).normal(0, noise, t.size)
    stamps = _stamps(t.size, rate_hz)
    scored = t >= 1.0

    def errors(states: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean((states[scored, 1:3] - np.stack([rate, accel], 1)[scored]) ** 2, axis=0))

    def causal(angle_filter) -> np.ndarray:
        out = np.empty((t.size, 3))
        for i, (s, v) in enumerate(zip(stamps.tolist(), y.tolist(), strict=True)):
            angle_filter.update(s, v)
            out[i] = angle_filter.state_at(s)
        return out

    grid = [(m, b) for m in ("constant_acceleration", "constant_jerk") for b in np.geomspace(1.0, 20.0, 14)]
    best_causal = np.min(
        [errors(causal(AngleFilter(FilterConfig(model=m, bandwidth_hz=b, noise_rad=noise)))) for m, b in grid], axis=0
    )
    best_smooth = np.min(
        [errors(smooth_rts(stamps, y, FilterConfig(model=m, bandwidth_hz=b, noise_rad=noise))) for m, b in grid], axis=0
    )
    assert np.all(errors(causal(make_angle_filter(AUTO_CONFIG))) <= 1.3 * best_causal)
    smoothed, tuning = smooth_record(stamps, y, AUTO_CONFIG)
    assert tuning is not None
    assert np.all(errors(smoothed) <= 1.3 * best_smooth)
    assert tuning.noise_rad == pytest.approx(noise, rel=0.1)
    assert tuning.rate_bandwidth_hz.shape == (t.size - 1,)


def test_make_angle_filter_picks_the_filter_the_settings_need() -> None:
    assert type(make_angle_filter(FilterConfig())) is AngleFilter
    assert isinstance(make_angle_filter(AUTO_CONFIG), AutoAngleFilter)
    assert isinstance(make_angle_filter(FilterConfig(model=AUTO, bandwidth_hz=5.0)), AutoAngleFilter)
    noise_only = make_angle_filter(FilterConfig(noise_rad=None))
    assert type(noise_only) is AngleFilter and noise_only.config.estimate_noise
    with pytest.raises(ValueError, match="make_angle_filter"):
        AngleFilter(AUTO_CONFIG)


def test_auto_filter_keeps_the_base_filters_rejections() -> None:
    angle_filter = make_angle_filter(AUTO_CONFIG)
    stamps = _stamps(400, 100.0).tolist()
    for s in stamps:
        angle_filter.update(s, 0.5)
    assert angle_filter.update(stamps[-1], 0.5).value == "duplicate"
    assert angle_filter.update(stamps[-2], 0.5).value == "out_of_order"
    assert angle_filter.update(stamps[-1] + 10**7, math.nan).value == "nonfinite"
    assert angle_filter.update(stamps[-1] + 10**7, 2.0).value == "outlier"
    assert angle_filter.tuning.ready
    np.testing.assert_allclose(angle_filter.state_at(stamps[-1]), [0.5, 0.0, 0.0], atol=1e-6)


# -- configuration -------------------------------------------------------------------------------


def test_auto_is_the_default_and_numbers_still_fix_the_tuning() -> None:
    config = estimator_config(default_values())
    assert (config.filter.model, config.filter.bandwidth_hz, config.filter.noise_rad) == (AUTO, None, None)
    assert config.filter.self_tuning and config.offset_filter.self_tuning
    fixed = estimator_config(
        default_values() | {"filter.bandwidth_hz": 4, "filter.noise_rad": 0.002, "filter.model": "constant_jerk"}
    )
    assert (fixed.filter.bandwidth_hz, fixed.filter.noise_rad, fixed.filter.self_tuning) == (4.0, 0.002, False)
    assert check_parameter("filter.bandwidth_hz", "auto") == AUTO
    for bad in ("fast", -1.0, 0.0, math.nan, True):
        with pytest.raises(ParameterFileError, match=r"filter\.bandwidth_hz"):
            check_parameter("filter.bandwidth_hz", bad)
    with pytest.raises(ParameterFileError, match=r"filter\.model"):
        check_parameter("filter.model", "constant_snap")


def test_jitter_and_a_change_of_sample_rate_keep_the_estimates() -> None:
    """Jittered stamps (+-20 %) and the rate doubling halfway: the gains follow the nominal interval
    and the rate estimate stays within 1.3x of the best fixed bandwidth's (exact filters, on a grid)."""
    rng = np.random.default_rng(4)
    t = np.concatenate([np.arange(0, 5, 0.01), np.arange(5, 10, 0.005)])
    t = t + rng.uniform(-0.2, 0.2, t.size) * np.where(t < 5, 0.01, 0.005)
    y = 0.3 / math.tau * np.sin(math.tau * t) + rng.normal(0, 1e-3, t.size)
    stamps = (10**9 + np.round(t * 1e9)).astype(np.int64).tolist()

    def rate_error(angle_filter) -> float:
        errors = []
        for s, v, ti in zip(stamps, y.tolist(), t.tolist(), strict=True):
            angle_filter.update(s, v)
            if ti > 1.0:
                errors.append(angle_filter.state_at(s)[1] - 0.3 * math.cos(math.tau * ti))
        return float(np.sqrt(np.mean(np.square(errors))))

    auto = make_angle_filter(AUTO_CONFIG)
    best = min(
        rate_error(AngleFilter(FilterConfig(model=m, bandwidth_hz=b, noise_rad=1e-3)))
        for m in ("constant_acceleration", "constant_jerk")
        for b in np.geomspace(0.5, 10.0, 14)
    )
    assert rate_error(auto) <= 1.3 * best
    assert auto.counters["reinitialised"] == 1
