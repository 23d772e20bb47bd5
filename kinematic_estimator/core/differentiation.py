"""Angle, rate and acceleration of noisy, stamped, possibly irregular angle samples.

A contact angle theta(t) (rad) arrives as samples stamped in integer nanoseconds, with white
measurement noise (about 1e-3 rad std) at 100 Hz - 1 kHz, possibly jittered or with gaps. This
module estimates ``[angle, rate, accel]`` per channel with a Kalman filter on an integrator chain:

* ``"constant_acceleration"`` (order n = 3): state ``[theta, rate, accel]``, white noise on accel';
* ``"constant_jerk"`` (order n = 4, the default): state ``[theta, rate, accel, jerk]``, white
  noise on jerk'.

Discretisation is exact for each sample's actual interval dt: ``F = exp(A dt)`` (``F_ij =
dt^(j-i) / (j-i)!``) and, for continuous white noise of spectral density q on the highest
derivative, ``Q_ij = q dt^(2n-1-i-j) / ((n-1-i)! (n-1-j)! (2n-1-i-j))``.

Tuning: from a sensor's noise and a sampling rate
--------------------------------------------------
Two numbers a user knows set the filter:

* ``noise_rad`` -- the angle sensor's noise std per sample (datasheet; or
  :func:`estimate_noise_std` on a recording; or ``estimate_noise=True`` to track it online);
* ``bandwidth_hz`` -- the motion's bandwidth. The steady-state filter of an n-integrator chain
  is a Butterworth-like low pass with cutoff ``omega_c = (q / R_c)^(1/(2n))``, where ``R_c =
  noise_rad^2 dt`` is the continuous-time noise density of samples taken every dt. So
  ``q = noise_rad^2 dt (2 pi bandwidth_hz)^(2n)`` (:func:`process_noise_density`; the
  bandwidth is capped at the Nyquist frequency ``1 / (2 dt)``).

dt there is the nominal sample period: the online filter uses the median of the last 31 sample
intervals (intervals longer than ``gap_s`` excluded), the offline smoother the median of all of them.
So one ``bandwidth_hz`` means the same cutoff at any sampling rate, and jitter does not change q.
Because q is proportional to ``noise_rad^2``, the gains of an angle-only filter depend only on
``bandwidth_hz`` (and the sampling). ``noise_rad`` sets the reported covariance, the weight of the
angle against a measured rate (``rate_noise_rad_s``) and the start-up transient.

The default ``bandwidth_hz`` = 6.0 was chosen by measurement (``python -m bench.bench_differentiation``)
on ``theta = 0.3 + 0.2 sin(2 pi 0.5 t) + 0.1 sin(2 pi 1.3 t)`` with 1e-3 rad noise: the causal
filter's truth-tuned optimum is 5 Hz at 100 Hz sampling and 6.5 Hz at 1 kHz, and 6 Hz comes
within 1.15x of the optimal rate and acceleration errors at both (over three noise seeds). The
optimum follows the Butterworth rule ``f_best ~ (noise_rad^2 dt)^(-1/(2n))``: for 1e-4 rad it
is 8 - 11 Hz, for 1e-2 rad 3 - 4 Hz (100 Hz - 1 kHz). So: faster motion content or a less noisy
or faster sensor -> a higher bandwidth, by the 2n-th root of the change in ``noise_rad^2 dt``.
A smoother (fixed lag, :func:`smooth_rts`) is best with about 0.6x the causal bandwidth.

Gaps, start-up, wrap-around, rejected samples
---------------------------------------------
The first sample, and any sample more than ``gap_s`` after the previous one, (re)initialise
the filter: angle as measured, rate as measured if given (else 0), accel (and jerk) 0, with a
large covariance on everything but the angle (std 10 rad/s, 1e3 rad/s^2, 1e5 rad/s^3; the
measured rate's own noise if given). The first n-1 samples then fix the derivatives almost by
interpolation (noisy: rate noise ~ noise_rad / dt), and the estimates settle within about
``1 / bandwidth_hz``: with the default 6 Hz (measured at 100 Hz and 1 kHz on the reference signal
above) the first 50 ms after a restart have 10 - 200x the steady-state rate and acceleration
errors, 50 - 100 ms 1.5 - 9x, and from about 0.15 s on the errors are at their steady level.
Angles may wrap at +-pi: the innovation is wrapped into (-pi, pi], the state angle is continuous
(unwrapped). A sample at the last accepted stamp is a duplicate, an older one is out of order,
a non-finite angle or rate is rejected; none of them changes the state.

Fixed-lag smoothing
-------------------
With ``fixed_lag_s > 0`` the filter keeps the last ``fixed_lag_s`` of samples (predicted means
and covariances, innovations and gains, all stored at update time) and
:meth:`AngleFilter.state_at` returns the Rauch-Tung-Striebel smoothed mean at a lagged stamp
by a backward pass over those samples (means only). The backward pass is evaluated in the
equivalent Bryson-Frazier adjoint form, ``x_s = x_pred + P_pred lambda``: identical means to the
classical ``x_s = x_filt + C (x_s' - x_pred')`` with ``C = P F^T P_pred^-1``, but without
inverting the badly conditioned predicted covariance. :func:`smooth_rts` is the same smoother
over a whole record (vectorised).

Cost (plain-float kernels for the 3x3 / 4x4 algebra, several times faster than numpy at this
size; F and Q cached per dt_ns): ``update`` ~3 us (CJ, angle only; ~4 us with a measured rate or
a 50 ms lag window), ``state_at`` ~1.4 us ahead and ~20 us 50 ms behind at 1 kHz (a 50-sample
backward pass), :func:`smooth_rts` ~2 s per 1e6 regular samples (see the benchmark).
"""

from __future__ import annotations

import enum
import itertools
import math
import operator
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MODELS",
    "AngleFilter",
    "FilterConfig",
    "UpdateStatus",
    "estimate_noise_std",
    "finite_difference",
    "model_order",
    "process_noise",
    "process_noise_density",
    "smooth_rts",
    "transition_matrix",
    "unwrap_angle",
    "wrap_angle",
]

MODELS = ("constant_acceleration", "constant_jerk")
_ORDER = {"constant_acceleration": 3, "constant_jerk": 4}

_INIT_STD = (10.0, 1e3, 1e5)  # initial std of rate (rad/s), accel (rad/s^2), jerk (rad/s^3)
_DT_WINDOW = 31  # intervals in the running median of dt
_DT_EVERY = 16  # recompute that median every this many intervals (and while the window fills)
_NOISE_WINDOW = 200  # samples in the online noise estimate
_NOISE_MIN = 100  # samples needed before the online estimate replaces the configured value
_NOISE_EVERY = 100  # recompute the online noise estimate every this many samples
_NOISE_DIFF_ORDER = 3  # k of the k-th differences used by estimate_noise_std
_CACHE_SIZE = 8  # (F, Q) entries kept, keyed by dt_ns
_CHUNK = 1 << 16  # samples per chunk of the offline mean passes
_CONVERGED_TOL = 1e-12  # relative change at which the offline Riccati recursion counts as steady
_TWO_PI = 2.0 * math.pi
_COUNTERS = ("accepted", "reinitialised", "duplicate", "out_of_order", "nonfinite", "outlier")


def model_order(model: str) -> int:
    """State dimension n of an integrator-chain model: 3 (constant acceleration) or 4 (constant jerk)."""
    try:
        return _ORDER[model]
    except KeyError:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}") from None


def _check_number(name: str, value: object, low: float, high: float, low_open: bool = True) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number, got {value!r}")
    too_low = value <= low if low_open else value < low
    if not math.isfinite(value) or too_low or value > high:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} must be finite and in {bracket}{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class FilterConfig:
    """Settings of :class:`AngleFilter` and :func:`smooth_rts` (see the module docstring for tuning).

    Attributes:
        model: integrator-chain model, one of :data:`MODELS`.
        noise_rad: measurement noise std of the angle sensor (rad), in (0, 1].
        bandwidth_hz: motion bandwidth (Hz), in (0, 1e4]: sets the process noise.
        rate_noise_rad_s: std of an optional measured rate (rad/s), in (0, 1e3].
        gap_s: a time gap larger than this (s) re-initialises the filter, in (0, 3600].
        fixed_lag_s: fixed-lag smoothing delay (s), in [0, 10]; 0 = plain causal filter.
        estimate_noise: estimate ``noise_rad`` from the data (online: sliding window of 200 samples).
        outlier_gate_sigma: an angle whose innovation exceeds this many predicted standard deviations
            is rejected as an outlier (state unchanged); :data:`OUTLIER_RESTART` of them in a row are
            a real jump and restart the filter from the measurement. 0 disables the gate.
    """

    model: str = "constant_jerk"
    noise_rad: float = 1e-3
    bandwidth_hz: float = 6.0
    rate_noise_rad_s: float = 1e-2
    gap_s: float = 0.1
    fixed_lag_s: float = 0.0
    estimate_noise: bool = False
    outlier_gate_sigma: float = 10.0

    def __post_init__(self) -> None:
        """Validate every field; raise ValueError naming the field and its allowed range."""
        model_order(self.model)
        _check_number("noise_rad", self.noise_rad, 0.0, 1.0)
        _check_number("bandwidth_hz", self.bandwidth_hz, 0.0, 1e4)
        _check_number("rate_noise_rad_s", self.rate_noise_rad_s, 0.0, 1e3)
        _check_number("gap_s", self.gap_s, 0.0, 3600.0)
        _check_number("fixed_lag_s", self.fixed_lag_s, 0.0, 10.0, low_open=False)
        _check_number("outlier_gate_sigma", self.outlier_gate_sigma, 0.0, 1e6, low_open=False)
        if not isinstance(self.estimate_noise, bool):
            raise ValueError(f"estimate_noise must be True or False, got {self.estimate_noise!r}")

    @property
    def order(self) -> int:
        """State dimension n of the model (3 or 4)."""
        return _ORDER[self.model]


class UpdateStatus(enum.Enum):
    """What :meth:`AngleFilter.update` did with a sample."""

    ACCEPTED = "accepted"
    REINITIALISED = "reinitialised"  # accepted, and the filter restarted (first sample or a gap)
    REJECTED_DUPLICATE = "duplicate"  # stamp equal to the last accepted one
    REJECTED_OUT_OF_ORDER = "out_of_order"  # stamp older than the last accepted one
    REJECTED_NONFINITE = "nonfinite"  # angle or rate NaN or infinite
    REJECTED_OUTLIER = "outlier"  # innovation beyond the gate (one wrong sample must not steer the filter)


#: Consecutive outliers after which the filter believes the measurements and restarts from them.
OUTLIER_RESTART = 5
#: An outlier is also at least this far (rad) from the prediction, so that a sensor noisier than
#: configured (noise_rad too small) is not taken for a stream of outliers.
OUTLIER_FLOOR_RAD = 0.2


# ---------------------------------------------------------------------------------------------
# angles


def wrap_angle(angle_rad: float) -> float:
    """The angle (rad) wrapped into (-pi, pi]."""
    return angle_rad - _TWO_PI * math.ceil((angle_rad - math.pi) / _TWO_PI)


def _wrap_array(angles_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    return angles_rad - _TWO_PI * np.ceil((angles_rad - np.pi) / _TWO_PI)


def unwrap_angle(previous_rad: float, angle_rad: float) -> float:
    """``angle_rad`` plus the multiple of 2 pi that brings it closest to ``previous_rad`` (rad).

    The result lies in ``(previous_rad - pi, previous_rad + pi]``.
    """
    return previous_rad + wrap_angle(angle_rad - previous_rad)


def _unwrap_series(angles_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Continuous version of a series of angles (N,): each step wrapped into (-pi, pi]."""
    if angles_rad.size < 2:
        return angles_rad.astype(np.float64, copy=True)
    steps = _wrap_array(np.diff(angles_rad))
    return np.concatenate(([angles_rad[0]], angles_rad[0] + np.cumsum(steps)))


# ---------------------------------------------------------------------------------------------
# the model: F, Q and q


def process_noise_density(noise_rad: float, dt_s: float, bandwidth_hz: float, order: int) -> float:
    """Spectral density q (rad^2 s^(1-2n)) of the white noise on the highest derivative.

    ``q = noise_rad^2 dt (2 pi f)^(2n)`` with ``f = min(bandwidth_hz, 1 / (2 dt))``: the
    steady-state filter is then a Butterworth-like low pass with cutoff f for samples every
    ``dt_s`` seconds. A cutoff above the Nyquist frequency means nothing (and makes P hopelessly
    ill-conditioned), hence the cap.
    """
    cutoff_hz = min(bandwidth_hz, 0.5 / dt_s)
    return noise_rad**2 * dt_s * (_TWO_PI * cutoff_hz) ** (2 * order)


def _taylor(dt_s: float, order: int) -> tuple[float, ...]:
    """``(dt, dt^2/2, ..., dt^(n-1)/(n-1)!)``: the off-diagonals of F = exp(A dt)."""
    return tuple(dt_s**k / math.factorial(k) for k in range(1, order))


def _pairs(order: int) -> tuple[tuple[int, int], ...]:
    """Index pairs (i, j), i <= j, of the packed upper triangle (row-major)."""
    return tuple((i, j) for i in range(order) for j in range(i, order))


def _q_coefficients(order: int) -> tuple[float, ...]:
    """Packed ``1 / ((n-1-i)! (n-1-j)! (2n-1-i-j))``, the dt-free factors of Q."""
    m = order - 1
    return tuple(1.0 / (math.factorial(m - i) * math.factorial(m - j) * (2 * m + 1 - i - j)) for i, j in _pairs(order))


_PAIRS = {n: _pairs(n) for n in _ORDER.values()}
_Q_COEF = {n: _q_coefficients(n) for n in _ORDER.values()}
_Q_POWER = {n: tuple(2 * n - 1 - i - j for i, j in _PAIRS[n]) for n in _ORDER.values()}
_DIAG = {n: tuple(_PAIRS[n].index((i, i)) for i in range(n)) for n in _ORDER.values()}
# _FULL[n][i][j]: position of P_ij in the packed triangle
_FULL = {
    n: tuple(tuple(_PAIRS[n].index((min(i, j), max(i, j))) for j in range(n)) for i in range(n))
    for n in _ORDER.values()
}


_INV_FACTORIAL = tuple(1.0 / math.factorial(k) for k in range(8))


def _discretise(dt_s: float, order: int, q_coef: tuple[float, ...]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(Taylor coefficients of F, packed Q) for an interval dt_s (s); ``q_coef = q * _Q_COEF[order]``."""
    powers = [1.0]
    for _ in range(2 * order - 1):
        powers.append(powers[-1] * dt_s)
    taylor = tuple([powers[k] * _INV_FACTORIAL[k] for k in range(1, order)])
    return taylor, tuple([c * powers[k] for c, k in zip(q_coef, _Q_POWER[order], strict=True)])


def _q_packed(dt_s: float, order: int, q: float) -> tuple[float, ...]:
    """Packed upper triangle of Q for an interval dt_s (s) and density q."""
    return _discretise(dt_s, order, tuple(q * c for c in _Q_COEF[order]))[1]


def transition_matrix(dt_s: float, order: int) -> NDArray[np.float64]:
    """F = exp(A dt) of an n-integrator chain, shape (n, n): ``F_ij = dt^(j-i) / (j-i)!`` (j >= i)."""
    c = (1.0, *_taylor(dt_s, order))
    return np.array([[c[j - i] if j >= i else 0.0 for j in range(order)] for i in range(order)])


def process_noise(dt_s: float, order: int, q: float) -> NDArray[np.float64]:
    """Discrete process noise Q, shape (n, n), of white noise density q on the n-th state's rate."""
    return _unpack(np.array(_q_packed(dt_s, order, q)), order)


def _unpack(packed: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    """Packed upper triangles (..., n(n+1)/2) -> full symmetric matrices (..., n, n)."""
    return packed[..., np.array(_FULL[order])]


# ---------------------------------------------------------------------------------------------
# scalar kernels (plain floats: several times faster than numpy for 3x3 / 4x4)


def _predict_mean3(x: tuple[float, ...], c: tuple[float, ...]) -> tuple[float, ...]:
    c1, c2 = c
    x0, x1, x2 = x
    return (x0 + c1 * x1 + c2 * x2, x1 + c1 * x2, x2)


def _predict_mean4(x: tuple[float, ...], c: tuple[float, ...]) -> tuple[float, ...]:
    c1, c2, c3 = c
    x0, x1, x2, x3 = x
    return (x0 + c1 * x1 + c2 * x2 + c3 * x3, x1 + c1 * x2 + c2 * x3, x2 + c1 * x3, x3)


def _predict_cov3(p: tuple[float, ...], c: tuple[float, ...], q: tuple[float, ...]) -> tuple[float, ...]:
    """Packed F P F^T + Q for n = 3 (F P first, then times F^T; upper triangles only)."""
    c1, c2 = c
    p00, p01, p02, p11, p12, p22 = p
    f00, f01, f02 = p00 + c1 * p01 + c2 * p02, p01 + c1 * p11 + c2 * p12, p02 + c1 * p12 + c2 * p22
    f11, f12 = p11 + c1 * p12, p12 + c1 * p22
    return (
        f00 + c1 * f01 + c2 * f02 + q[0],
        f01 + c1 * f02 + q[1],
        f02 + q[2],
        f11 + c1 * f12 + q[3],
        f12 + q[4],
        p22 + q[5],
    )


def _predict_cov4(p: tuple[float, ...], c: tuple[float, ...], q: tuple[float, ...]) -> tuple[float, ...]:
    """Packed F P F^T + Q for n = 4 (F P first, then times F^T; upper triangles only)."""
    c1, c2, c3 = c
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
    f00 = p00 + c1 * p01 + c2 * p02 + c3 * p03
    f01 = p01 + c1 * p11 + c2 * p12 + c3 * p13
    f02 = p02 + c1 * p12 + c2 * p22 + c3 * p23
    f03 = p03 + c1 * p13 + c2 * p23 + c3 * p33
    f11, f12, f13 = p11 + c1 * p12 + c2 * p13, p12 + c1 * p22 + c2 * p23, p13 + c1 * p23 + c2 * p33
    f22, f23 = p22 + c1 * p23, p23 + c1 * p33
    return (
        f00 + c1 * f01 + c2 * f02 + c3 * f03 + q[0],
        f01 + c1 * f02 + c2 * f03 + q[1],
        f02 + c1 * f03 + q[2],
        f03 + q[3],
        f11 + c1 * f12 + c2 * f13 + q[4],
        f12 + c1 * f13 + q[5],
        f13 + q[6],
        f22 + c1 * f23 + q[7],
        f23 + q[8],
        p33 + q[9],
    )


_PREDICT_MEAN = {3: _predict_mean3, 4: _predict_mean4}
_PREDICT_COV = {3: _predict_cov3, 4: _predict_cov4}


# One scalar measurement update as the backward pass needs it: (measured state index, innovation /
# innovation variance, Kalman gain (n,)). A plain tuple: a NamedTuple costs ~0.3 us per sample here.
_Correction = tuple[int, float, tuple[float, ...]]
_Update = tuple[tuple[float, ...], tuple[float, ...], _Correction]


def _angle_update3(x: tuple[float, ...], p: tuple[float, ...], innovation: float, r: float) -> _Update:
    """Kalman update of (x, packed P), n = 3, by an angle innovation of variance p00 + r."""
    p00, p01, p02, p11, p12, p22 = p
    s = p00 + r
    w = innovation / s
    g0, g1, g2 = p00 / s, p01 / s, p02 / s
    x0, x1, x2 = x
    x = (x0 + p00 * w, x1 + p01 * w, x2 + p02 * w)
    p = (p00 - g0 * p00, p01 - g0 * p01, p02 - g0 * p02, p11 - g1 * p01, p12 - g1 * p02, p22 - g2 * p02)
    return x, p, (0, w, (g0, g1, g2))


def _angle_update4(x: tuple[float, ...], p: tuple[float, ...], innovation: float, r: float) -> _Update:
    """Kalman update of (x, packed P), n = 4, by an angle innovation of variance p00 + r."""
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
    s = p00 + r
    w = innovation / s
    g0, g1, g2, g3 = p00 / s, p01 / s, p02 / s, p03 / s
    x0, x1, x2, x3 = x
    x = (x0 + p00 * w, x1 + p01 * w, x2 + p02 * w, x3 + p03 * w)
    p = (
        *(p00 - g0 * p00, p01 - g0 * p01, p02 - g0 * p02, p03 - g0 * p03),
        *(p11 - g1 * p01, p12 - g1 * p02, p13 - g1 * p03),
        *(p22 - g2 * p02, p23 - g2 * p03, p33 - g3 * p03),
    )
    return x, p, (0, w, (g0, g1, g2, g3))


def _rate_update3(x: tuple[float, ...], p: tuple[float, ...], innovation: float, r: float) -> _Update:
    """Kalman update of (x, packed P), n = 3, by a rate innovation of variance p11 + r."""
    p00, p01, p02, p11, p12, p22 = p
    s = p11 + r
    w = innovation / s
    g0, g1, g2 = p01 / s, p11 / s, p12 / s
    x0, x1, x2 = x
    x = (x0 + p01 * w, x1 + p11 * w, x2 + p12 * w)
    p = (p00 - g0 * p01, p01 - g0 * p11, p02 - g0 * p12, p11 - g1 * p11, p12 - g1 * p12, p22 - g2 * p12)
    return x, p, (1, w, (g0, g1, g2))


def _rate_update4(x: tuple[float, ...], p: tuple[float, ...], innovation: float, r: float) -> _Update:
    """Kalman update of (x, packed P), n = 4, by a rate innovation of variance p11 + r."""
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
    s = p11 + r
    w = innovation / s
    g0, g1, g2, g3 = p01 / s, p11 / s, p12 / s, p13 / s
    x0, x1, x2, x3 = x
    x = (x0 + p01 * w, x1 + p11 * w, x2 + p12 * w, x3 + p13 * w)
    p = (
        *(p00 - g0 * p01, p01 - g0 * p11, p02 - g0 * p12, p03 - g0 * p13),
        *(p11 - g1 * p11, p12 - g1 * p12, p13 - g1 * p13),
        *(p22 - g2 * p12, p23 - g2 * p13, p33 - g3 * p13),
    )
    return x, p, (1, w, (g0, g1, g2, g3))


_ANGLE_UPDATE = {3: _angle_update3, 4: _angle_update4}
_RATE_UPDATE = {3: _rate_update3, 4: _rate_update4}


def _initial_state(
    order: int, angle: float, rate: float | None, r_angle: float, r_rate: float
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(x0, packed P0) at a (re)initialisation: angle (and rate) measured, the rest 0 and uncertain."""
    x = [angle, 0.0 if rate is None else rate] + [0.0] * (order - 2)
    var = [r_angle, _INIT_STD[0] ** 2 if rate is None else r_rate] + [s**2 for s in _INIT_STD[1 : order - 1]]
    p = tuple(var[i] if i == j else 0.0 for i, j in _PAIRS[order])
    return tuple(x), p


# ---------------------------------------------------------------------------------------------
# the online filter


class _Stored(NamedTuple):
    """A sample of the fixed-lag window: what the backward pass needs, stored at update time."""

    stamp_ns: int
    x_pred: tuple[float, ...]  # predicted mean (before this sample's measurement)
    p_pred: tuple[float, ...]  # packed predicted covariance
    taylor: tuple[float, ...] | None  # F from the previous sample (None at a (re)initialisation)
    corrections: tuple[_Correction, ...]


def _backward3(window: deque[_Stored], stamp: int) -> tuple[_Stored, tuple[float, ...]]:
    """Adjoint pass (n = 3) from the newest stored sample back to the latest one <= stamp.

    Returns that sample and its adjoint lambda (before its measurement update), so that the
    smoothed mean there is ``x_pred + P_pred lambda``.
    """
    l0 = l1 = l2 = 0.0
    for entry in reversed(window):
        for index, w, (g0, g1, g2) in reversed(entry.corrections):  # lambda += e_h (w - g . lambda)
            if index == 0:
                l0 += w - (g0 * l0 + g1 * l1 + g2 * l2)
            else:
                l1 += w - (g0 * l0 + g1 * l1 + g2 * l2)
        if entry.stamp_ns <= stamp:
            return entry, (l0, l1, l2)
        c1, c2 = entry.taylor  # type: ignore[misc]
        l2 += c1 * l1 + c2 * l0  # lambda = F^T lambda
        l1 += c1 * l0
    raise ValueError("stamp is older than the fixed-lag window")


def _backward4(window: deque[_Stored], stamp: int) -> tuple[_Stored, tuple[float, ...]]:
    """Adjoint pass (n = 4) from the newest stored sample back to the latest one <= stamp.

    Returns that sample and its adjoint lambda (before its measurement update), so that the
    smoothed mean there is ``x_pred + P_pred lambda``.
    """
    l0 = l1 = l2 = l3 = 0.0
    for entry in reversed(window):
        for index, w, (g0, g1, g2, g3) in reversed(entry.corrections):  # lambda += e_h (w - g . lambda)
            if index == 0:
                l0 += w - (g0 * l0 + g1 * l1 + g2 * l2 + g3 * l3)
            else:
                l1 += w - (g0 * l0 + g1 * l1 + g2 * l2 + g3 * l3)
        if entry.stamp_ns <= stamp:
            return entry, (l0, l1, l2, l3)
        c1, c2, c3 = entry.taylor  # type: ignore[misc]
        l3 += c1 * l2 + c2 * l1 + c3 * l0  # lambda = F^T lambda
        l2 += c1 * l1 + c2 * l0
        l1 += c1 * l0
    raise ValueError("stamp is older than the fixed-lag window")


_BACKWARD = {3: _backward3, 4: _backward4}


class AngleFilter:
    """Online Kalman filter on an integrator chain, exactly discretised for each sample's actual dt.

    One filter per channel. Feed samples with :meth:`update` in stamp order; read estimates with
    :meth:`state_at` (predicted ahead of the last sample, fixed-lag smoothed behind it).
    """

    def __init__(self, config: FilterConfig) -> None:
        """Create a filter with the given settings (validated by :class:`FilterConfig`)."""
        if not isinstance(config, FilterConfig):
            raise TypeError(f"config must be a FilterConfig, got {type(config).__name__}")
        self._config = config
        self._n = config.order
        self._gap_ns = round(config.gap_s * 1e9)
        self._lag_ns = round(config.fixed_lag_s * 1e9)
        self._predict_mean = _PREDICT_MEAN[self._n]
        self._predict_cov = _PREDICT_COV[self._n]
        self._angle_update = _ANGLE_UPDATE[self._n]
        self._rate_update = _RATE_UPDATE[self._n]
        self._r_rate = config.rate_noise_rad_s**2
        self.reset()

    def reset(self) -> None:
        """Forget everything: state, window, noise estimate, dt history and counters."""
        self._x: tuple[float, ...] = ()
        self._p: tuple[float, ...] = ()
        self._last: int | None = None
        self._counts = dict.fromkeys(_COUNTERS, 0)
        self._window: deque[_Stored] = deque()
        self._dts: deque[int] = deque(maxlen=_DT_WINDOW)
        self._dt_nominal_ns = 0
        self._noise = self._config.noise_rad
        self._r = self._noise**2
        self._angles: deque[float] = deque(maxlen=_NOISE_WINDOW)
        self._since_noise = 0
        self._q_coef: tuple[float, ...] = ()
        self._cache: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        self._outliers_in_row = 0

    @property
    def config(self) -> FilterConfig:
        """The settings this filter was made with."""
        return self._config

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp (ns) of the last accepted sample; None before the first."""
        return self._last

    @property
    def counters(self) -> dict[str, int]:
        """Samples by outcome: accepted (including reinitialised), reinitialised, and the rejections.

        ``accepted + duplicate + out_of_order + nonfinite + outlier`` is the number of :meth:`update` calls.
        """
        return dict(self._counts)

    @property
    def noise_rad(self) -> float:
        """Measurement noise std (rad) in use: the online estimate, or the configured value."""
        return self._noise

    def update(self, stamp_ns: int, angle_rad: float, rate_rad_s: float | None = None) -> UpdateStatus:
        """Process one sample: angle (rad, may be wrapped) and optionally a measured rate (rad/s).

        Args:
            stamp_ns: sample time, integer nanoseconds.
            angle_rad: measured angle (rad).
            rate_rad_s: measured rate (rad/s), with noise ``config.rate_noise_rad_s``; None if absent.

        Returns:
            What happened; a rejected sample leaves the state unchanged.
        """
        stamp = operator.index(stamp_ns)
        angle = float(angle_rad)
        rate = None if rate_rad_s is None else float(rate_rad_s)
        status = self._classify(stamp, angle, rate)
        if status is UpdateStatus.ACCEPTED and self._is_outlier(stamp, angle):
            self._outliers_in_row += 1
            status = UpdateStatus.REJECTED_OUTLIER
            if self._outliers_in_row >= OUTLIER_RESTART:
                status = UpdateStatus.REINITIALISED
        if status is UpdateStatus.ACCEPTED or status is UpdateStatus.REINITIALISED:
            self._outliers_in_row = 0
        self._counts[status.value] += 1
        if status is UpdateStatus.ACCEPTED or status is UpdateStatus.REINITIALISED:
            if status is UpdateStatus.REINITIALISED:
                self._counts["accepted"] += 1
                self._reinitialise(stamp, angle, rate)
            else:
                self._step(stamp, angle, rate)
            self._last = stamp
            if self._config.estimate_noise:
                self._observe_noise(angle)
        return status

    def _classify(self, stamp: int, angle: float, rate: float | None) -> UpdateStatus:
        if not math.isfinite(angle) or (rate is not None and not math.isfinite(rate)):
            return UpdateStatus.REJECTED_NONFINITE
        last = self._last
        if last is None or stamp - last > self._gap_ns:
            return UpdateStatus.REINITIALISED
        if stamp == last:
            return UpdateStatus.REJECTED_DUPLICATE
        if stamp < last:
            return UpdateStatus.REJECTED_OUT_OF_ORDER
        return UpdateStatus.ACCEPTED

    def _is_outlier(self, stamp: int, angle: float) -> bool:
        """Whether the angle's innovation is beyond the gate (in predicted standard deviations)."""
        gate = self._config.outlier_gate_sigma
        if gate <= 0.0 or not self._q_coef:  # no process noise yet: the second sample after a start
            return False
        taylor, q = self._model(stamp - self._last)  # type: ignore[operator]
        predicted = self._predict_mean(self._x, taylor)[0]
        variance = self._predict_cov(self._p, taylor, q)[0] + self._r
        innovation = wrap_angle(angle - predicted)
        return innovation * innovation > max(gate * gate * variance, OUTLIER_FLOOR_RAD * OUTLIER_FLOOR_RAD)

    def _reinitialise(self, stamp: int, angle: float, rate: float | None) -> None:
        self._x, self._p = _initial_state(self._n, angle, rate, self._r, self._r_rate)
        if self._lag_ns > 0:
            self._window.clear()
            self._window.append(_Stored(stamp, self._x, self._p, None, ()))

    def _step(self, stamp: int, angle: float, rate: float | None) -> None:
        dt_ns = stamp - self._last  # type: ignore[operator]
        self._note_interval(dt_ns)
        taylor, q = self._model(dt_ns)
        x_pred = self._predict_mean(self._x, taylor)
        p_pred = self._predict_cov(self._p, taylor, q)
        x, p, first = self._angle_update(x_pred, p_pred, wrap_angle(angle - x_pred[0]), self._r)
        corrections: tuple[_Correction, ...] = (first,)
        if rate is not None:
            x, p, second = self._rate_update(x, p, rate - x[1], self._r_rate)
            corrections = (first, second)
        self._x, self._p = x, p
        if self._lag_ns > 0:
            self._store(_Stored(stamp, x_pred, p_pred, taylor, corrections))

    def _store(self, entry: _Stored) -> None:
        window = self._window
        window.append(entry)
        cutoff = entry.stamp_ns - self._lag_ns
        while len(window) > 1 and window[1].stamp_ns <= cutoff:
            window.popleft()

    def _model(self, dt_ns: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(F's Taylor coefficients, packed Q) for an interval, from a small LRU cache keyed by dt_ns."""
        cache = self._cache
        entry = cache.pop(dt_ns, None)
        if entry is None:
            entry = _discretise(dt_ns * 1e-9, self._n, self._q_coef)
            if len(cache) >= _CACHE_SIZE:
                del cache[next(iter(cache))]
        cache[dt_ns] = entry
        return entry

    def _note_interval(self, dt_ns: int) -> None:
        """Track the nominal dt (running median of recent intervals) and keep q in step with it."""
        dts = self._dts
        dts.append(dt_ns)
        if len(dts) < _DT_WINDOW or self._counts["accepted"] % _DT_EVERY == 0:
            nominal = sorted(dts)[len(dts) // 2]
            if nominal != self._dt_nominal_ns:
                self._dt_nominal_ns = nominal
                self._refresh_q()

    def _refresh_q(self) -> None:
        cfg = self._config
        q = process_noise_density(self._noise, self._dt_nominal_ns * 1e-9, cfg.bandwidth_hz, self._n)
        self._q_coef = tuple(q * c for c in _Q_COEF[self._n])
        self._cache.clear()

    def _observe_noise(self, angle: float) -> None:
        """Online noise estimate: every _NOISE_EVERY samples, from the last _NOISE_WINDOW angles."""
        self._angles.append(angle)
        self._since_noise += 1
        if len(self._angles) >= _NOISE_MIN and self._since_noise >= _NOISE_EVERY:
            self._since_noise = 0
            estimate = estimate_noise_std(np.fromiter(self._angles, np.float64, len(self._angles)))
            self._noise = max(estimate, 1e-6 * self._config.noise_rad)
            self._r = self._noise**2
            if self._dt_nominal_ns:
                self._refresh_q()

    def state_at(self, stamp_ns: int) -> NDArray[np.float64] | None:
        """Estimated ``[angle (rad), rate (rad/s), accel (rad/s^2)]`` at a stamp (ns), shape (3,).

        At or after the last sample: the filtered state propagated by the model (mean only).
        Within the fixed-lag window (``last - fixed_lag_s <= stamp < last``): the smoothed state at
        the latest sample not after ``stamp``, propagated to ``stamp``. Otherwise (older than the
        window, before the first sample since the last (re)initialisation, nothing yet): None.
        """
        stamp = operator.index(stamp_ns)
        last = self._last
        if last is None:
            return None
        if stamp >= last:
            return self._propagate(self._x, stamp - last)
        if stamp < last - self._lag_ns or not self._window or stamp < self._window[0].stamp_ns:
            return None
        return self._smoothed(stamp)

    def _propagate(self, x: tuple[float, ...], dt_ns: int) -> NDArray[np.float64]:
        if dt_ns:
            x = self._predict_mean(x, _taylor(dt_ns * 1e-9, self._n))
        return np.array(x[:3])

    def _smoothed(self, stamp: int) -> NDArray[np.float64]:
        """Fixed-lag smoothed state at stamp: ``x_pred + P_pred lambda`` there, then propagated."""
        entry, lam = _BACKWARD[self._n](self._window, stamp)
        p = entry.p_pred
        x = tuple(
            xi + sum([p[k] * v for k, v in zip(row, lam, strict=True)])
            for xi, row in zip(entry.x_pred, _FULL[self._n], strict=True)
        )
        return self._propagate(x, stamp - entry.stamp_ns)


# ---------------------------------------------------------------------------------------------
# offline: noise estimate, finite differences, RTS smoother


def estimate_noise_std(angles_rad: ArrayLike) -> float:
    """White-noise std (rad) of a smooth signal plus noise, from its k-th differences (k = 3).

    The k-th difference of white noise of std sigma has variance ``sigma^2 C(2k, k)`` (20 for
    k = 3), while a smooth signal's shrinks like ``(omega dt)^k``. k = 3 makes the signal's share
    negligible for motion well below the sampling rate: for the 1.3 Hz, 0.1 rad component of the
    reference signal at 100 Hz, 5e-5 rad against 4.5e-3 rad of differenced 1e-3 rad noise. Measured
    on that signal (20 seeds): k = 1 overestimates 5.6x, k = 2 by 2 %, k = 3 is unbiased; k = 4, 5
    are unbiased too but spread more on short windows (std 10 - 11 % on 200 samples, against 8.5 %
    for k = 3), as the differences of a larger k are correlated over more samples. The spread is
    the median absolute deviation (MAD, times 1.4826), so that a few outliers, steps or wrap-arounds
    do not matter; angles are unwrapped first. Relative std of the result: about 5 % on 1000
    samples, 9 % on 200.

    Args:
        angles_rad: samples (N,), N >= 5, equally spaced or nearly so.

    Raises:
        ValueError: fewer than 5 samples, or a non-finite one.
    """
    a = np.asarray(angles_rad, dtype=np.float64).ravel()
    k = _NOISE_DIFF_ORDER
    if a.size < k + 2:
        raise ValueError(f"estimate_noise_std needs at least {k + 2} samples, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"angles_rad[{_first_bad(~np.isfinite(a))}] is not finite")
    d = np.diff(_wrap_array(np.diff(a)), k - 1)
    mad = np.median(np.abs(d - np.median(d)))
    return float(1.482602218505602 * mad / math.sqrt(math.comb(2 * k, k)))


def _quadratic_derivatives(
    t: NDArray[np.float64], f: NDArray[np.float64], at: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """First and second derivative at ``at`` (M,) of the quadratics through (t, f), shape (M, 3)."""
    d1 = np.zeros(at.shape)
    d2 = np.zeros(at.shape)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        denom = (t[:, i] - t[:, j]) * (t[:, i] - t[:, k])
        d1 += f[:, i] * ((at - t[:, j]) + (at - t[:, k])) / denom
        d2 += f[:, i] * 2.0 / denom
    return d1, d2


def finite_difference(stamps_ns: ArrayLike, angles_rad: ArrayLike, span: int = 1) -> NDArray[np.float64]:
    """Naive baseline: ``[angle, rate, accel]`` (N, 3) by 3-point differences on the (irregular) grid.

    Each sample takes the derivatives of the quadratic through the samples ``span`` before and
    after it and itself (near the ends: through the nearest such triple). The rate is
    second-order accurate on any grid; the acceleration is second-order on a uniform grid and
    first-order (error ``(h2 - h1) theta''' / 3``) on an irregular one. Angles are unwrapped; no
    smoothing beyond the stencil's width.

    Args:
        stamps_ns: strictly increasing stamps (N,), integer ns.
        angles_rad: angles (N,), rad.
        span: stencil half-width in samples (>= 1; 1 = nearest neighbours).
    """
    if isinstance(span, bool) or not isinstance(span, int) or span < 1:
        raise ValueError(f"span must be an integer >= 1, got {span!r}")
    t_ns, y, _ = _validated_series(stamps_ns, angles_rad, None)
    out = np.zeros((y.size, 3))
    out[:, 0] = y
    if y.size == 2:
        out[:, 1] = (y[1] - y[0]) / ((t_ns[1] - t_ns[0]) * 1e-9)
    if y.size < 3:
        return out
    span = min(span, (y.size - 1) // 2)
    t = (t_ns - t_ns[0]) * 1e-9
    centre = np.clip(np.arange(y.size), span, y.size - 1 - span)
    nodes = centre[:, None] + span * np.arange(-1, 2)
    out[:, 1], out[:, 2] = _quadratic_derivatives(t[nodes], y[nodes], t)
    return out


def _first_bad(mask: NDArray[np.bool_]) -> int:
    return int(np.argmax(mask))


def _validated_series(
    stamps_ns: ArrayLike, angles_rad: ArrayLike, rates_rad_s: ArrayLike | None
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64] | None]:
    """(stamps, unwrapped angles, rates) as arrays, checked: 1-D, same length, finite, increasing."""
    t = np.asarray(stamps_ns)
    if t.dtype.kind not in "iu":
        raise ValueError(f"stamps_ns must be integer nanoseconds, got dtype {t.dtype}")
    t = t.astype(np.int64)
    y = np.asarray(angles_rad, dtype=np.float64)
    if t.ndim != 1 or t.size == 0 or y.shape != t.shape:
        raise ValueError(f"stamps_ns and angles_rad must be non-empty, 1-D, equal length: {t.shape}, {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"angles_rad[{_first_bad(~np.isfinite(y))}] is not finite")
    rates = None
    if rates_rad_s is not None:
        rates = np.asarray(rates_rad_s, dtype=np.float64)
        if rates.shape != t.shape:
            raise ValueError(f"rates_rad_s must have the shape of stamps_ns {t.shape}, got {rates.shape}")
        if not np.all(np.isfinite(rates)):
            raise ValueError(f"rates_rad_s[{_first_bad(~np.isfinite(rates))}] is not finite")
    steps = np.diff(t)
    if np.any(steps <= 0):
        bad = _first_bad(steps <= 0) + 1
        raise ValueError(f"stamps_ns must be strictly increasing: stamps_ns[{bad}] <= stamps_ns[{bad - 1}]")
    return t, _unwrap_series(y), rates


def _linear_recursion(m: NDArray[np.float64], u: NDArray[np.float64], x0: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve ``x_j = m_j x_{j-1} + u_j`` for j = 0..L-1 from ``x_{-1} = x0``: m (L, n, n), u (L, n) -> (L, n).

    Vectorised over c = L // b blocks of b ~ sqrt(L) steps (copied block-major so that each step
    reads contiguous memory): one pass through all blocks at once from zero state, which also
    yields each block's transition product; a short sequential pass for the block start states;
    a second pass through all blocks from those. The last L mod b steps run one by one.
    """
    size, n = u.shape
    b = max(1, math.isqrt(size))
    blocks = size // b
    whole = blocks * b
    mb = np.ascontiguousarray(m[:whole].reshape(blocks, b, n, n).swapaxes(0, 1))
    ub = np.ascontiguousarray(u[:whole].reshape(blocks, b, n).swapaxes(0, 1))
    local, phi = ub[0].copy(), mb[0].copy()
    for j in range(1, b):
        local = np.einsum("cik,ck->ci", mb[j], local) + ub[j]
        phi = mb[j] @ phi
    starts = np.empty((blocks, n))
    state = np.asarray(x0, dtype=np.float64)
    for c in range(blocks):
        starts[c] = state
        state = phi[c] @ state + local[c]
    out_b = np.empty((b, blocks, n))
    for j in range(b):
        starts = np.einsum("cik,ck->ci", mb[j], starts) + ub[j]
        out_b[j] = starts
    out = np.empty((size, n))
    out[:whole] = out_b.swapaxes(0, 1).reshape(whole, n)
    for j in range(whole, size):
        state = m[j] @ state + u[j]
        out[j] = state
    return out


def _taylor_table(dt_s: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    """``dt^k / k!`` for k = 0..n-1, shape (L, n)."""
    k = np.arange(order)
    return dt_s[:, None] ** k / np.array([math.factorial(i) for i in k])


def _transition_table(taylor: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    """Stacked F, shape (L, n, n), from the Taylor table (L, n)."""
    f = np.zeros((taylor.shape[0], order * order))
    for i in range(order):
        f[:, i * (order + 1) : (i + 1) * order] = taylor[:, : order - i]
    return f.reshape(-1, order, order)


def _apply_transition(taylor: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Stacked F v, shape (L, n), with F given by its Taylor table (L, n) and v (L, n)."""
    order = v.shape[1]
    out = v.copy()
    for i in range(order - 1):
        for k in range(i + 1, order):
            out[:, i] += taylor[:, k - i] * v[:, k]
    return out


def _packed_matvec(p: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Stacked P v, shape (L, n), for packed symmetric P (L, n(n+1)/2) and v (L, n)."""
    order = v.shape[1]
    out = np.zeros_like(v)
    for i, row in enumerate(_FULL[order]):
        for j, k in enumerate(row):
            out[:, i] += p[:, k] * v[:, j]
    return out


def _run_ends(dt_ns: NDArray[np.int64]) -> NDArray[np.int64]:
    """For each interval, the end (exclusive index) of its run of equal intervals."""
    bounds = np.append(np.flatnonzero(dt_ns[1:] != dt_ns[:-1]) + 1, dt_ns.size)
    return bounds[np.searchsorted(bounds, np.arange(dt_ns.size), side="right")]


def _converged(new: tuple[float, ...], old: tuple[float, ...], order: int) -> bool:
    scale = [math.sqrt(max(new[d], 0.0)) for d in _DIAG[order]]
    return all(
        abs(a - b) <= _CONVERGED_TOL * scale[i] * scale[j] for a, b, (i, j) in zip(new, old, _PAIRS[order], strict=True)
    )


def _update_cov(p: tuple[float, ...], r: tuple[float, float | None], order: int) -> tuple[float, ...]:
    """Packed covariance after an angle measurement of variance r[0] (and a rate one of r[1])."""
    zero = (0.0,) * order
    p = _ANGLE_UPDATE[order](zero, p, 0.0, r[0])[1]
    return p if r[1] is None else _RATE_UPDATE[order](zero, p, 0.0, r[1])[1]


def _riccati(
    p0: tuple[float, ...],
    dt_ns: NDArray[np.int64],
    taylor: NDArray[np.float64],
    q: NDArray[np.float64],
    r: tuple[float, float | None],
) -> NDArray[np.float64]:
    """Predicted packed covariances (L, n(n+1)/2) of the L samples after the initial one.

    Plain-float recursion (the kernels of :class:`AngleFilter`), reading the tables a chunk at a
    time. Within a run of equal intervals it stops once converged and repeats the fixed point:
    regular sampling costs a few thousand steps, not L.
    """
    order = taylor.shape[1]
    predict = _PREDICT_COV[order]
    dts, ends = dt_ns.tolist(), _run_ends(dt_ns)
    out = np.empty((len(dts), len(p0)))
    rows: list[tuple[float, ...]] = []
    start = i = 0
    p = prev = p0
    while i < len(dts):
        chunk = slice(i, i + 4096)
        for c, qc in zip(taylor[chunk, 1:].tolist(), q[chunk].tolist(), strict=True):
            p_pred = predict(p, c, qc)
            steady = i > start and dts[i] == dts[i - 1] and _converged(p_pred, prev, order)
            p, prev = _update_cov(p_pred, r, order), p_pred
            if steady:  # repeat the fixed point to the end of the run, then read the next chunk
                end = int(ends[i])
                out[start:i] = np.array(rows).reshape(-1, len(p0))
                out[i:end] = p_pred
                rows, start, i = [], end, end
                break
            rows.append(p_pred)
            i += 1
    out[start:] = np.array(rows).reshape(-1, len(p0))
    return out


def _gains(
    p_pred: NDArray[np.float64], r: tuple[float, float | None]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Kalman gains K (L, n, m) and inverse innovation covariances S^-1 (L, m, m); m = 1 or 2."""
    order = _ORDER_OF_PACKED[p_pred.shape[1]]
    col0 = p_pred[:, list(_FULL[order][0])]
    if r[1] is None:
        s_inv = 1.0 / (col0[:, 0] + r[0])
        return (col0 * s_inv[:, None])[:, :, None], s_inv[:, None, None]
    col1 = p_pred[:, list(_FULL[order][1])]
    a, b, d = col0[:, 0] + r[0], col0[:, 1], col1[:, 1] + r[1]
    s_inv = np.stack((np.stack((d, -b), -1), np.stack((-b, a), -1)), -2) / (a * d - b * b)[:, None, None]
    return np.stack((col0, col1), axis=2) @ s_inv, s_inv


_ORDER_OF_PACKED = {n * (n + 1) // 2: n for n in _ORDER.values()}


def _forward_means(
    taylor: NDArray[np.float64],
    gain: NDArray[np.float64],
    s_inv: NDArray[np.float64],
    ys: NDArray[np.float64],
    x0: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Forward pass over L samples after a filtered state x0 (n,).

    ``x_filt_k = (I - K_k H) F_k x_filt_{k-1} + K_k y_k``, solved as one linear recursion.

    Returns:
        predicted means x_pred (L, n), adjoint inputs ``w = H^T S^-1 nu`` (L, n), last x_filt (n,).
    """
    m = ys.shape[1]
    closed = _transition_table(taylor, x0.size)
    hf = closed[:, :m, :].copy()
    for h in range(m):  # (I - K H) F = F - K (H F)
        closed -= gain[:, :, h, None] * hf[:, None, h, :]
    x_filt = _linear_recursion(closed, np.einsum("lim,lm->li", gain, ys), x0)
    x_pred = _apply_transition(taylor, np.concatenate((x0[None], x_filt[:-1])))
    weights = np.zeros_like(x_pred)
    weights[:, :m] = np.einsum("lmk,lk->lm", s_inv, ys - x_pred[:, :m])
    return x_pred, weights, x_filt[-1]


def _backward_adjoints(
    taylor_next: NDArray[np.float64],
    gain: NDArray[np.float64],
    weights: NDArray[np.float64],
    lam_after: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Adjoints (L, n): ``lambda_k = (F_{k+1} (I - K_k H))^T lambda_{k+1} + w_k``, backwards.

    taylor_next: Taylor table of F_{k+1} (L, n); lam_after: lambda after the last sample (n,).
    """
    back = _transition_table(taylor_next, weights.shape[1])  # F_{k+1} - (F_{k+1} K_k) H
    for h in range(gain.shape[2]):
        back[:, :, h] -= _apply_transition(taylor_next, gain[:, :, h])
    return _linear_recursion(back.transpose(0, 2, 1)[::-1], weights[::-1], lam_after)[::-1]


def _chunks(size: int) -> list[slice]:
    """Consecutive slices of at most _CHUNK elements covering range(size)."""
    return [slice(a, min(a + _CHUNK, size)) for a in range(0, size, _CHUNK)]


def _smooth_segment(
    t_ns: NDArray[np.int64],
    y: NDArray[np.float64],
    rates: NDArray[np.float64] | None,
    order: int,
    r: tuple[float, float],
    q: float,
) -> NDArray[np.float64]:
    """Smoothed full states (M, n) of one gap-free segment of M samples.

    The mean passes run over chunks of _CHUNK samples (bounded temporaries), carrying the
    filtered state forwards and the adjoint backwards from chunk to chunk.
    """
    x0_t, p0_t = _initial_state(order, float(y[0]), None if rates is None else float(rates[0]), *r)
    out = np.empty((y.size, order))
    out[0] = x0_t
    if y.size == 1:
        return out
    dt_ns = np.diff(t_ns)
    taylor = _taylor_table(dt_ns * 1e-9, order)
    q_table = q * np.array(_Q_COEF[order]) * (dt_ns * 1e-9)[:, None] ** np.array(_Q_POWER[order])
    r_used = (r[0], None if rates is None else r[1])
    p_pred = _riccati(p0_t, dt_ns, taylor, q_table, r_used)
    gain, s_inv = _gains(p_pred, r_used)
    ys = y[1:, None] if rates is None else np.stack((y[1:], rates[1:]), axis=1)
    x_pred, weights, x = np.empty_like(taylor), np.empty_like(taylor), np.array(x0_t)
    for c in _chunks(dt_ns.size):
        x_pred[c], weights[c], x = _forward_means(taylor[c], gain[c], s_inv[c], ys[c], x)
    taylor_next = np.concatenate((taylor[1:], taylor[-1:]))  # the last row meets lambda = 0
    lam = np.zeros(order)
    for c in reversed(_chunks(dt_ns.size)):
        lam_c = _backward_adjoints(taylor_next[c], gain[c], weights[c], lam)
        out[c.start + 1 : c.stop + 1] = x_pred[c] + _packed_matvec(p_pred[c], lam_c)
        lam = lam_c[0]
    lam0 = transition_matrix(float(dt_ns[0]) * 1e-9, order).T @ lam  # the initial sample: no update
    out[0] += _unpack(np.array(p0_t), order) @ lam0
    return out


def smooth_rts(
    stamps_ns: ArrayLike,
    angles_rad: ArrayLike,
    config: FilterConfig,
    rates_rad_s: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Offline (non-causal) Rauch-Tung-Striebel smoother on the model of ``config``.

    The forward filter is :class:`AngleFilter`'s (same initialisation, same q, with dt the median
    of all intervals not longer than ``gap_s``; with ``config.estimate_noise`` the noise is
    :func:`estimate_noise_std` of the whole record). Segments split at gaps longer than ``gap_s``
    are smoothed independently. Angles are unwrapped first (each step into (-pi, pi]). The
    smoother is best with about 0.6x the causal filter's bandwidth (on the reference signal of the
    module docstring: 3 - 4 Hz, where the default 6 Hz suits the causal filter).

    Vectorised (:func:`_linear_recursion`, in chunks of 65536 samples); only the covariance
    recursion runs per sample in plain floats, and on regular sampling only until it has
    converged. Measured: 1e6 samples in ~2.5 s regular, ~6 s with jittered stamps.

    Args:
        stamps_ns: strictly increasing stamps (N,), integer ns.
        angles_rad: measured angles (N,), rad.
        config: model and tuning (``fixed_lag_s`` is ignored).
        rates_rad_s: optional measured rates (N,), rad/s, noise ``config.rate_noise_rad_s``.

    Returns:
        ``[angle, rate, accel]`` per sample, shape (N, 3).

    Raises:
        ValueError: non-increasing stamps or non-finite values (naming the first bad index), or
            mismatched shapes.
    """
    t, y, rates = _validated_series(stamps_ns, angles_rad, rates_rad_s)
    order = config.order
    gap_ns = round(config.gap_s * 1e9)
    steps = np.diff(t)
    inside = steps[steps <= gap_ns]
    dt_nominal = float(np.median(inside)) * 1e-9 if inside.size else 1.0
    noise = config.noise_rad
    if config.estimate_noise and y.size >= _NOISE_DIFF_ORDER + 2:
        noise = max(estimate_noise_std(y), 1e-6 * config.noise_rad)
    q = process_noise_density(noise, dt_nominal, config.bandwidth_hz, order)
    r = (noise**2, config.rate_noise_rad_s**2)
    bounds = np.concatenate(([0], np.flatnonzero(steps > gap_ns) + 1, [y.size]))
    out = np.empty((y.size, 3))
    for a, b in itertools.pairwise(bounds.tolist()):
        seg_rates = None if rates is None else rates[a:b]
        out[a:b] = _smooth_segment(t[a:b], y[a:b], seg_rates, order, r, q)[:, :3]
    return out
