"""The online filter's steady state, run as one tight loop per order (:meth:`AngleFilter.update_batch`).

On regular sampling the covariance recursion of :class:`~.online.AngleFilter` reaches an exact
floating-point fixed point after some hundreds of samples: ``P`` after an update is bit for bit ``P``
before it. From then on, while every interval is the same and nothing changes q, r or the model,
each update is the mean recursion alone with constant gains. The loops here do exactly the float
operations the kernels of :mod:`.kernels` do for it, in the same order -- predict, wrap the
innovation, outlier gate, angle update, rate update -- so their numbers are the per-sample
filter's, bit for bit, at a fraction of the cost (no covariance, no tuples, no calls). A sample they
cannot take as such ends the loop, and :meth:`AngleFilter.update` takes it: the caller checks the
intervals, finiteness and rates of a run beforehand with numpy, the loop itself only the gate.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence
from typing import NamedTuple

__all__ = ["STEADY_RUN", "SteadyGains"]


class SteadyGains(NamedTuple):
    """What the fixed point's updates need: interval, F's Taylor coefficients, the gain columns.

    ``angle_column``: row 0 of the predicted covariance (P_pred[0, :]); ``angle_variance``:
    P_pred[0, 0] + r; ``gate``: the squared innovation beyond which a sample is an outlier (inf:
    no gate); ``rate_column``/``rate_variance``: row 1 of the covariance after the angle update and
    P[1, 1] + r_rate, or None when the steady samples carry no rate.
    """

    dt_ns: int
    taylor: tuple[float, ...]
    angle_column: tuple[float, ...]
    angle_variance: float
    gate: float
    rate_column: tuple[float, ...] | None
    rate_variance: float


def _run4(
    gains: SteadyGains,
    x: tuple[float, ...],
    angles: Sequence[float],
    rates: Sequence[float] | None,
    start: int,
    stop: int,
    states: MutableSequence[float],
) -> tuple[int, tuple[float, ...]]:
    """Steady updates (n = 4) of samples ``start..stop-1``, whose intervals, finiteness and rates the
    caller has checked; appends each state to ``states``; returns (where it stopped, x)."""
    (c1, c2, c3), (p00, p01, p02, p03) = gains.taylor, gains.angle_column
    s, gate, tau, pi, ceil = gains.angle_variance, gains.gate, math.tau, math.pi, math.ceil
    with_rate = gains.rate_column is not None
    m01, m11, m12, m13 = gains.rate_column or (0.0, 0.0, 0.0, 0.0)
    s2 = gains.rate_variance
    x0, x1, x2, x3 = x
    extend = states.extend
    near = gate < _NEAR  # non-outliers are within 3 rad of the prediction: wrapping them is a no-op
    for i in range(start, stop):
        pred0 = x0 + c1 * x1 + c2 * x2 + c3 * x3
        innovation = angles[i] - pred0
        if not near:
            innovation = innovation - tau * ceil((innovation - pi) / tau)
        if innovation * innovation > gate:
            return i, (x0, x1, x2, x3)
        w = innovation / s
        x0, x1, x2, x3 = pred0 + p00 * w, x1 + c1 * x2 + c2 * x3 + p01 * w, x2 + c1 * x3 + p02 * w, x3 + p03 * w
        if with_rate:
            w = (rates[i] - x1) / s2  # type: ignore[index]
            x0, x1, x2, x3 = x0 + m01 * w, x1 + m11 * w, x2 + m12 * w, x3 + m13 * w
        extend((x0, x1, x2, x3))
    return stop, (x0, x1, x2, x3)


def _run3(
    gains: SteadyGains,
    x: tuple[float, ...],
    angles: Sequence[float],
    rates: Sequence[float] | None,
    start: int,
    stop: int,
    states: MutableSequence[float],
) -> tuple[int, tuple[float, ...]]:
    """Steady updates (n = 3) of samples ``start..stop-1`` (as :func:`_run4`)."""
    (c1, c2), (p00, p01, p02) = gains.taylor, gains.angle_column
    s, gate, tau, pi, ceil = gains.angle_variance, gains.gate, math.tau, math.pi, math.ceil
    with_rate = gains.rate_column is not None
    m01, m11, m12 = gains.rate_column or (0.0, 0.0, 0.0)
    s2 = gains.rate_variance
    x0, x1, x2 = x
    extend = states.extend
    near = gate < _NEAR
    for i in range(start, stop):
        pred0 = x0 + c1 * x1 + c2 * x2
        innovation = angles[i] - pred0
        if not near:
            innovation = innovation - tau * ceil((innovation - pi) / tau)
        if innovation * innovation > gate:
            return i, (x0, x1, x2)
        w = innovation / s
        x0, x1, x2 = pred0 + p00 * w, x1 + c1 * x2 + p01 * w, x2 + p02 * w
        if with_rate:
            w = (rates[i] - x1) / s2  # type: ignore[index]
            x0, x1, x2 = x0 + m01 * w, x1 + m11 * w, x2 + m12 * w
        extend((x0, x1, x2))
    return stop, (x0, x1, x2)


#: Below this squared gate, a sample that passes it is within 3 rad of the prediction, where
#: ``wrap_angle`` changes nothing (``ceil((d - pi) / tau)`` is 0 for |d| < 3, and ``d - 0.0`` is ``d``).
_NEAR = 9.0

#: The steady loop of each order.
STEADY_RUN = {3: _run3, 4: _run4}
