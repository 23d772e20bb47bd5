"""The offline Rauch-Tung-Striebel smoother over a whole record, vectorised.

The forward filter is :class:`~.online.AngleFilter`'s (same model, initialisation and q); the
backward pass is evaluated in the Bryson-Frazier adjoint form ``x_s = x_pred + P_pred lambda``
(identical means to the classical RTS form, without inverting the badly conditioned predicted
covariance). Only the covariance recursion runs per sample, in plain floats (:mod:`.kernels`), and
on regular sampling only until it has converged; the mean passes are linear recursions solved in
blocks with numpy, over chunks of :data:`CHUNK_SAMPLES` samples (bounded temporaries). Measured:
1e6 samples in ~2.5 s regular, ~6 s with jittered stamps.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematic_estimator.core.differentiation.angles import validated_series
from kinematic_estimator.core.differentiation.config import FilterConfig
from kinematic_estimator.core.differentiation.kernels import ANGLE_UPDATE, PREDICT_COV, RATE_UPDATE, initial_state
from kinematic_estimator.core.differentiation.model import (
    DIAG,
    FULL,
    ORDERS,
    PAIRS,
    Q_COEF,
    Q_POWER,
    process_noise_density,
    transition_matrix,
    unpack,
)
from kinematic_estimator.core.differentiation.noise import DIFFERENCE_ORDER, estimate_noise_std

__all__ = [
    "CHUNK_SAMPLES",
    "smooth_rts",
]

CHUNK_SAMPLES = 1 << 16  # samples per chunk of the offline mean passes

_CONVERGED_TOL = 1e-12  # relative change at which the offline Riccati recursion counts as steady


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
    for i, row in enumerate(FULL[order]):
        for j, k in enumerate(row):
            out[:, i] += p[:, k] * v[:, j]
    return out


def _run_ends(dt_ns: NDArray[np.int64]) -> NDArray[np.int64]:
    """For each interval, the end (exclusive index) of its run of equal intervals."""
    bounds = np.append(np.flatnonzero(dt_ns[1:] != dt_ns[:-1]) + 1, dt_ns.size)
    return bounds[np.searchsorted(bounds, np.arange(dt_ns.size), side="right")]


def _converged(new: tuple[float, ...], old: tuple[float, ...], order: int) -> bool:
    scale = [math.sqrt(max(new[d], 0.0)) for d in DIAG[order]]
    return all(
        abs(a - b) <= _CONVERGED_TOL * scale[i] * scale[j] for a, b, (i, j) in zip(new, old, PAIRS[order], strict=True)
    )


def _update_cov(p: tuple[float, ...], r: tuple[float, float | None], order: int) -> tuple[float, ...]:
    """Packed covariance after an angle measurement of variance r[0] (and a rate one of r[1])."""
    zero = (0.0,) * order
    p = ANGLE_UPDATE[order](zero, p, 0.0, r[0])[1]
    return p if r[1] is None else RATE_UPDATE[order](zero, p, 0.0, r[1])[1]


def _riccati(
    p0: tuple[float, ...],
    dt_ns: NDArray[np.int64],  # or any key per interval that is equal where dt and q are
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
    predict = PREDICT_COV[order]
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
    col0 = p_pred[:, list(FULL[order][0])]
    if r[1] is None:
        s_inv = 1.0 / (col0[:, 0] + r[0])
        return (col0 * s_inv[:, None])[:, :, None], s_inv[:, None, None]
    col1 = p_pred[:, list(FULL[order][1])]
    a, b, d = col0[:, 0] + r[0], col0[:, 1], col1[:, 1] + r[1]
    s_inv = np.stack((np.stack((d, -b), -1), np.stack((-b, a), -1)), -2) / (a * d - b * b)[:, None, None]
    return np.stack((col0, col1), axis=2) @ s_inv, s_inv


_ORDER_OF_PACKED = {n * (n + 1) // 2: n for n in ORDERS.values()}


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
    """Consecutive slices of at most CHUNK_SAMPLES elements covering range(size)."""
    return [slice(a, min(a + CHUNK_SAMPLES, size)) for a in range(0, size, CHUNK_SAMPLES)]


def _smooth_segment(
    t_ns: NDArray[np.int64],
    y: NDArray[np.float64],
    rates: NDArray[np.float64] | None,
    order: int,
    r: tuple[float, float],
    q: float | NDArray[np.float64],
) -> NDArray[np.float64]:
    """Smoothed full states (M, n) of one gap-free segment of M samples; q one value or one per interval (M - 1,).

    The mean passes run over chunks of CHUNK_SAMPLES samples (bounded temporaries), carrying the
    filtered state forwards and the adjoint backwards from chunk to chunk.
    """
    x0_t, p0_t = initial_state(order, float(y[0]), None if rates is None else float(rates[0]), *r)
    out = np.empty((y.size, order))
    out[0] = x0_t
    if y.size == 1:
        return out
    dt_ns = np.diff(t_ns)
    taylor = _taylor_table(dt_ns * 1e-9, order)
    q_table = (
        np.asarray(q, dtype=np.float64).reshape(-1, 1)
        * np.array(Q_COEF[order])
        * (dt_ns * 1e-9)[:, None] ** np.array(Q_POWER[order])
    )
    r_used = (r[0], None if rates is None else r[1])
    runs = dt_ns  # the covariance repeats its fixed point only along intervals of equal dt and q
    if np.ndim(q) == 1:
        pairs = np.stack((dt_ns, np.asarray(q, dtype=np.float64).view(np.int64)), axis=1)
        runs = np.unique(pairs, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)
    p_pred = _riccati(p0_t, runs, taylor, q_table, r_used)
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
    out[0] += unpack(np.array(p0_t), order) @ lam0
    return out


def smooth_rts(
    stamps_ns: ArrayLike,
    angles_rad: ArrayLike,
    config: FilterConfig,
    rates_rad_s: ArrayLike | None = None,
    process_noise: float | ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Offline (non-causal) Rauch-Tung-Striebel smoother on the model of ``config``.

    The forward filter is :class:`AngleFilter`'s (same initialisation, same q, with dt the median
    of all intervals not longer than ``gap_s``; with ``config.estimate_noise`` the noise is
    :func:`estimate_noise_std` of the whole record). Segments split at gaps longer than ``gap_s``
    are smoothed independently. Angles are unwrapped first (each step into (-pi, pi]). The
    smoother is best with about 0.6x the causal filter's bandwidth (on the reference signal of the
    tuning notes, ``docs/filter_tuning.md``: 3 - 4 Hz, where the default 6 Hz suits the causal filter).

    Vectorised (:func:`_linear_recursion`, in chunks of 65536 samples); only the covariance
    recursion runs per sample in plain floats, and on regular sampling only until it has
    converged. Measured: 1e6 samples in ~2.5 s regular, ~6 s with jittered stamps.

    Args:
        stamps_ns: strictly increasing stamps (N,), integer ns.
        angles_rad: measured angles (N,), rad.
        config: model and tuning (``fixed_lag_s`` is ignored).
        rates_rad_s: optional measured rates (N,), rad/s, noise ``config.rate_noise_rad_s``.
        process_noise: q (rad^2 s^(1-2n)) to use instead of the one from ``config``: one value, or
            one per interval (N - 1,) -- interval k ends at sample k + 1 (the self-tuning
            smoother's choice, :mod:`.tuning`).

    Returns:
        ``[angle, rate, accel]`` per sample, shape (N, 3).

    Raises:
        ValueError: non-increasing stamps or non-finite values (naming the first bad index), or
            mismatched shapes.
    """
    t, y, rates = validated_series(stamps_ns, angles_rad, rates_rad_s)
    order = config.order
    gap_ns = round(config.gap_s * 1e9)
    steps = np.diff(t)
    inside = steps[steps <= gap_ns]
    dt_nominal = float(np.median(inside)) * 1e-9 if inside.size else 1.0
    noise = config.noise_rad if config.noise_rad is not None else 1e-3
    if (config.estimate_noise or config.noise_rad is None) and y.size >= DIFFERENCE_ORDER + 2:
        noise = max(estimate_noise_std(y), 1e-6 * noise)
    if process_noise is None:
        if config.bandwidth_hz is None:
            raise ValueError("smooth_rts needs a bandwidth or process_noise: use the tuning module for auto")
        q = process_noise_density(noise, dt_nominal, config.bandwidth_hz, order)
    else:
        q = np.broadcast_to(np.asarray(process_noise, dtype=np.float64), (max(y.size - 1, 0),))
    r = (noise**2, config.rate_noise_rad_s**2)
    bounds = np.concatenate(([0], np.flatnonzero(steps > gap_ns) + 1, [y.size]))
    out = np.empty((y.size, 3))
    for a, b in itertools.pairwise(bounds.tolist()):
        seg_rates = None if rates is None else rates[a:b]
        seg_q = q if np.ndim(q) == 0 else q[a : max(a, b - 1)]
        out[a:b] = _smooth_segment(t[a:b], y[a:b], seg_rates, order, r, seg_q)[:, :3]
    return out
