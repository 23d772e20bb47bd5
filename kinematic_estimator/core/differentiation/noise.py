"""The measurement noise of a recorded angle series, from its k-th differences."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from kinematic_estimator.core.differentiation.angles import first_bad, wrap_array

__all__ = [
    "DIFFERENCE_ORDER",
    "estimate_noise_std",
]

DIFFERENCE_ORDER = 3  # k of the k-th differences used by estimate_noise_std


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
    k = DIFFERENCE_ORDER
    if a.size < k + 2:
        raise ValueError(f"estimate_noise_std needs at least {k + 2} samples, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"angles_rad[{first_bad(~np.isfinite(a))}] is not finite")
    d = np.diff(wrap_array(np.diff(a)), k - 1)
    mad = np.median(np.abs(d - np.median(d)))
    return float(1.482602218505602 * mad / math.sqrt(math.comb(2 * k, k)))
