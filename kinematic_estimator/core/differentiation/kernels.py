"""Plain-float kernels of the Kalman algebra for n = 3 and n = 4 (several times faster than numpy at
this size), written out per order; the tables (:data:`PREDICT_MEAN`, ...) pick one by order.

* predict: mean ``F x`` and packed covariance ``F P F^T + Q``, F given by its Taylor coefficients;
* update: by an angle measurement (state 0) or a rate measurement (state 1), returning the
  :data:`Correction` the fixed-lag backward pass needs;
* :func:`initial_state`: the state and covariance of a (re)initialisation;
* backward: the adjoint (Bryson-Frazier) pass over a fixed-lag window of :class:`LagEntry`.

Each n = 3 kernel is its n = 4 twin with one state fewer; they are kept apart (not generated) on
purpose: unrolled straight-line code is what makes them fast.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

from kinematic_estimator.core.differentiation.model import PAIRS

__all__ = [
    "ANGLE_COV",
    "ANGLE_UPDATE",
    "BACKWARD",
    "INITIAL_STD",
    "PREDICT_COV",
    "PREDICT_MEAN",
    "RATE_UPDATE",
    "Correction",
    "LagEntry",
    "initial_state",
]

INITIAL_STD = (10.0, 1e3, 1e5)  # initial std of rate (rad/s), accel (rad/s^2), jerk (rad/s^3)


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


PREDICT_MEAN = {3: _predict_mean3, 4: _predict_mean4}

PREDICT_COV = {3: _predict_cov3, 4: _predict_cov4}

# One scalar measurement update as the backward pass needs it: (measured state index, innovation /
# innovation variance, Kalman gain (n,)). A plain tuple: a NamedTuple costs ~0.3 us per sample here.
Correction = tuple[int, float, tuple[float, ...]]

_Update = tuple[tuple[float, ...], tuple[float, ...], Correction]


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


def _angle_cov3(p: tuple[float, ...], r: float) -> tuple[float, ...]:
    """The covariance :func:`_angle_update3` leaves (the same operations), without the mean."""
    p00, p01, p02, p11, p12, p22 = p
    s = p00 + r
    g0, g1, g2 = p00 / s, p01 / s, p02 / s
    return (p00 - g0 * p00, p01 - g0 * p01, p02 - g0 * p02, p11 - g1 * p01, p12 - g1 * p02, p22 - g2 * p02)


def _angle_cov4(p: tuple[float, ...], r: float) -> tuple[float, ...]:
    """The covariance :func:`_angle_update4` leaves (the same operations), without the mean."""
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
    s = p00 + r
    g0, g1, g2, g3 = p00 / s, p01 / s, p02 / s, p03 / s
    return (
        *(p00 - g0 * p00, p01 - g0 * p01, p02 - g0 * p02, p03 - g0 * p03),
        *(p11 - g1 * p01, p12 - g1 * p02, p13 - g1 * p03),
        *(p22 - g2 * p02, p23 - g2 * p03, p33 - g3 * p03),
    )


ANGLE_UPDATE = {3: _angle_update3, 4: _angle_update4}

#: The covariance after an angle update, without the mean (the smoother's Riccati recursion).
ANGLE_COV = {3: _angle_cov3, 4: _angle_cov4}

RATE_UPDATE = {3: _rate_update3, 4: _rate_update4}


def initial_state(
    order: int, angle: float, rate: float | None, r_angle: float, r_rate: float
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(x0, packed P0) at a (re)initialisation: angle (and rate) measured, the rest 0 and uncertain."""
    x = [angle, 0.0 if rate is None else rate] + [0.0] * (order - 2)
    var = [r_angle, INITIAL_STD[0] ** 2 if rate is None else r_rate] + [s**2 for s in INITIAL_STD[1 : order - 1]]
    p = tuple(var[i] if i == j else 0.0 for i, j in PAIRS[order])
    return tuple(x), p


class LagEntry(NamedTuple):
    """A sample of the fixed-lag window: what the backward pass needs, stored at update time."""

    stamp_ns: int
    x_pred: tuple[float, ...]  # predicted mean (before this sample's measurement)
    p_pred: tuple[float, ...]  # packed predicted covariance
    taylor: tuple[float, ...] | None  # F from the previous sample (None at a (re)initialisation)
    corrections: tuple[Correction, ...]


def _backward3(window: deque[LagEntry], stamp: int) -> tuple[LagEntry, tuple[float, ...]]:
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


def _backward4(window: deque[LagEntry], stamp: int) -> tuple[LagEntry, tuple[float, ...]]:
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


BACKWARD = {3: _backward3, 4: _backward4}
