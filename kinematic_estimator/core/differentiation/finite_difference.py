"""The naive baseline the filters are measured against: 3-point finite differences."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematic_estimator.core.differentiation.angles import validated_series

__all__ = [
    "finite_difference",
]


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
    t_ns, y, _ = validated_series(stamps_ns, angles_rad, None)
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
