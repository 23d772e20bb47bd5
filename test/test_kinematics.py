"""Tests of :mod:`kinematic_estimator.core.kinematics` against references built without it.

* A sympy model from first principles (eqs. 7, 8, 10): p3 through each arm, the closure solved for
  (l1, l2), everything differentiated in time with theta_i(t), x_rl(t), y_rl(t) as functions.
* A hand-solved symmetric configuration.
* Properties: both branches of eq. 10 meet; eqs. 14-18 agree with 5-point central differences of
  eqs. 7 and 11 along smooth trajectories; eq. 16 with differences of eq. 12; batch == scalar;
  the paper's conclusion 1 (no rolling without sliding and vice versa, arms fixed).
* Validity flags and geometry checks.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
import sympy as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kinematic_estimator.core import kinematics as km
from kinematic_estimator.core.kinematics import ArmGeometry, Validity

__all__: list[str] = []

PROPERTY_SETTINGS = settings(max_examples=40, deadline=None)
FD_STEP_S = 1e-3
THRESHOLD = 0.05
V_GEOMETRY = ArmGeometry(arm_radius_m=0.06, left_arm_offset_m=(-0.6, 0.0), link_lengths_m=(0.5, 0.5))
V_THETA = np.array([2.0, math.pi - 2.0])


# --------------------------------------------------------------------------------------------------
# The sympy reference (independent of the module under test)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """Numeric functions of (r_a, q, q', q'') with q = (theta1, theta2, x_rl, y_rl).

    Each returns a (2,) array: l, l', l'', p3 (right branch), p3 (left branch), p3', p3''.
    """

    funcs: dict[str, Callable[..., object]]

    def __call__(self, name: str, r: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Evaluate the reference quantity ``name`` at one point."""
        args = (r, *q, *qd, *qdd)
        return np.asarray(self.funcs[name](*args), dtype=float).reshape(2)


@functools.cache
def reference() -> Reference:
    """Build the model: p3 via each arm (eqs. 7, 8 with 9), closure (eq. 10) solved for l."""
    t, r = sp.symbols("t r_a", real=True)
    q_t = [sp.Function(n, real=True)(t) for n in ("theta1", "theta2", "x_rl", "y_rl")]
    th1, th2, x, y = q_t
    l1, l2 = sp.symbols("l1 l2", real=True)
    right = sp.Matrix([r * sp.cos(th1), r * sp.sin(th1)]) + l1 * sp.Matrix([-sp.sin(th1), sp.cos(th1)])
    left = sp.Matrix([x, y]) + r * sp.Matrix([sp.cos(th2), sp.sin(th2)]) + l2 * sp.Matrix([sp.sin(th2), -sp.cos(th2)])
    (sol,) = sp.solve(list(right - left), [l1, l2], dict=True)
    lengths = sp.Matrix([sol[l1], sol[l2]])
    p3 = right.subs(l1, sol[l1])
    exprs = {
        "l": lengths,
        "l_rate": lengths.diff(t),
        "l_accel": lengths.diff(t, 2),
        "p3": p3,
        "p3_left": left.subs(l2, sol[l2]),
        "p3_rate": p3.diff(t),
        "p3_accel": p3.diff(t, 2),
    }
    return Reference(_lambdify(exprs, t, r, q_t))


def _lambdify(exprs: dict[str, sp.Matrix], t: sp.Symbol, r: sp.Symbol, q_t: list) -> dict:
    """Replace q(t), q'(t), q''(t) by plain symbols (highest order first) and lambdify."""
    q = sp.symbols("q0:4", real=True)
    qd = sp.symbols("qd0:4", real=True)
    qdd = sp.symbols("qdd0:4", real=True)
    subs = [(f.diff(t, 2), s) for f, s in zip(q_t, qdd, strict=True)]
    subs += [(f.diff(t), s) for f, s in zip(q_t, qd, strict=True)]
    subs += list(zip(q_t, q, strict=True))
    return {name: sp.lambdify((r, *q, *qd, *qdd), e.subs(subs), "numpy") for name, e in exprs.items()}


@dataclass(frozen=True)
class Point:
    """One kinematic state: angles, offset and their first two derivatives, and r_a."""

    r: float
    theta: np.ndarray
    theta_rate: np.ndarray
    theta_accel: np.ndarray
    offset: np.ndarray
    offset_rate: np.ndarray
    offset_accel: np.ndarray

    def q(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q', q'') with q = (theta1, theta2, x_rl, y_rl)."""
        return (
            np.concatenate((self.theta, self.offset)),
            np.concatenate((self.theta_rate, self.offset_rate)),
            np.concatenate((self.theta_accel, self.offset_accel)),
        )


def _point(r: float, *vectors: tuple[float, float]) -> Point:
    """A Point from r and six 2-vectors (theta, theta', theta'', offset, offset', offset'')."""
    return Point(r, *(np.array(v, dtype=float) for v in vectors))


POINTS = [
    _point(0.06, (2.0, math.pi - 2.0), (0.0, 0.0), (0.0, 0.0), (-0.6, 0.0), (0.0, 0.0), (0.0, 0.0)),
    _point(0.06, (2.1, 0.9), (0.3, -0.2), (1.5, -0.7), (-0.6, 0.05), (0.0, 0.0), (0.0, 0.0)),
    # moving arms: nonzero offset rate and acceleration
    _point(0.05, (1.8, 1.2), (-0.4, 0.5), (0.2, 2.0), (-0.5, -0.1), (0.03, -0.02), (0.4, 0.25)),
    _point(0.08, (2.6, 0.4), (1.1, 0.7), (-3.0, 1.0), (-0.7, 0.2), (-0.1, 0.05), (-0.3, 0.6)),
    # an unusual but non-singular configuration (angles beyond +-pi, arms side by side in y)
    _point(0.03, (4.0, -0.5), (0.6, -1.2), (0.0, 0.9), (0.1, 0.5), (0.02, 0.2), (-0.5, -0.1)),
]


def _module_values(p: Point) -> dict[str, np.ndarray]:
    """The module's functions evaluated at p, keyed like the reference."""
    l = km.link_lengths(p.theta, p.r, p.offset)
    l_rate = km.link_rates(p.theta, p.theta_rate, l, p.r, p.offset_rate)
    l_accel = km.link_accelerations(p.theta, p.theta_rate, p.theta_accel, l, l_rate, p.r, p.offset_accel)
    return {
        "l": l,
        "l_rate": l_rate,
        "l_accel": l_accel,
        "p3": km.passive_joint_position(p.theta, l, p.r),
        "p3_left": km.passive_joint_position_left(p.theta, l, p.r, p.offset),
        "p3_rate": km.passive_joint_velocity(p.theta, p.theta_rate, l, l_rate, p.r),
        "p3_accel": km.passive_joint_acceleration(p.theta, p.theta_rate, p.theta_accel, l, l_rate, l_accel, p.r),
    }


@pytest.mark.parametrize("point", POINTS, ids=lambda p: f"theta={p.theta.tolist()}")
def test_functions_match_sympy_reference(point: Point) -> None:
    """Eqs. 7, 8, 11, 14, 15, 17, 18 equal the symbolic model at fixed points."""
    got = _module_values(point)
    for name, value in got.items():
        expected = reference()(name, point.r, *point.q())
        np.testing.assert_allclose(value, expected, rtol=1e-9, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("point", POINTS, ids=lambda p: f"theta={p.theta.tolist()}")
def test_solve_matches_sympy_reference(point: Point) -> None:
    """solve() end to end, including eqs. 12, 16, 19 and q3, against the symbolic model."""
    ref = functools.partial(reference(), r=point.r, q=point.q()[0], qd=point.q()[1], qdd=point.q()[2])
    theta_ref = point.theta + np.array([0.1, -0.05])
    l_ref = np.array([0.25, 0.35])
    sol = km.solve(
        point.theta,
        point.theta_rate,
        point.theta_accel,
        ArmGeometry(point.r, (-0.6, 0.0), (10.0, 10.0)),
        theta_ref,
        l_ref,
        THRESHOLD,
        left_arm_offset_m=point.offset,
        left_arm_offset_rate=point.offset_rate,
        left_arm_offset_accel=point.offset_accel,
    )
    sign = np.array([1.0, -1.0])
    expected = {
        "l": ref("l"),
        "l_rate": ref("l_rate"),
        "l_accel": ref("l_accel"),
        "p3": ref("p3"),
        "p3_rate": ref("p3_rate"),
        "p3_accel": ref("p3_accel"),
        "d": ref("l") - l_ref + sign * point.r * (point.theta - theta_ref),
        "d_rate": ref("l_rate") + sign * point.r * point.theta_rate,
        "d_accel": ref("l_accel") + sign * point.r * point.theta_accel,
    }
    for name, value in expected.items():
        np.testing.assert_allclose(getattr(sol, name), value, rtol=1e-9, atol=1e-12, err_msg=name)
    assert sol.q3 == pytest.approx(point.theta[1] - point.theta[0])
    assert sol.singularity_margin == pytest.approx(abs(math.sin(point.theta[0] - point.theta[1])))


# --------------------------------------------------------------------------------------------------
# Hand-solved symmetric V
# --------------------------------------------------------------------------------------------------


def test_symmetric_v_by_hand() -> None:
    """theta = (2, pi - 2), r_a = 0.06, offset (-0.6, 0): the mirror image about x = -0.3.

    By symmetry p3 = (-0.3, y) and l1 = l2 = l. From eq. 7's x component, r_a cos 2 - l sin 2 = -0.3:
    cos 2 = -0.4161468, sin 2 = 0.9092974, so l = (0.3 - 0.0249688) / 0.9092974 = 0.3024656 m, and
    y = r_a sin 2 + l cos 2 = 0.0545578 - 0.1258701 = -0.0713123 m.
    """
    sol = km.solve(V_THETA, (0.0, 0.0), (0.0, 0.0), V_GEOMETRY, V_THETA, (0.3, 0.3), THRESHOLD)
    np.testing.assert_allclose(sol.l, [0.3024656, 0.3024656], atol=1e-7)
    np.testing.assert_allclose(sol.p3, [-0.3, -0.0713123], atol=1e-7)
    assert sol.l[0] == pytest.approx(sol.l[1], abs=1e-15)
    np.testing.assert_allclose(sol.d, sol.l - 0.3, atol=1e-15)
    assert int(sol.flags) == Validity.VALID
    assert sol.q3 == pytest.approx(math.pi - 4.0)


def test_symmetric_v_mirrored_motion_by_hand() -> None:
    """Mirrored rolling theta' = (w, -w), theta'' = (a, -a) keeps the V symmetric: p3x' = p3x'' = 0.

    Differentiating r_a c1 - l s1 = -0.3 once: l' = -w (r_a s1 + l c1) / s1
    = -w (0.06 + 0.3024656 * (-0.4576576)) = 0.0784257 w; twice:
    l'' = (-(r_a c1 - l s1) w^2 - 2 c1 w l' - (r_a s1 + l c1) a) / s1, and l2 = l1 throughout.
    """
    w, a = 0.7, -1.3
    r, c1, s1 = 0.06, math.cos(2.0), math.sin(2.0)
    l = (0.3 + r * c1) / s1
    l_rate = -w * (r * s1 + l * c1) / s1
    l_accel = (-(r * c1 - l * s1) * w**2 - 2.0 * c1 * w * l_rate - (r * s1 + l * c1) * a) / s1
    assert l_rate == pytest.approx(0.0784257 * w, abs=1e-7)
    sol = km.solve(V_THETA, (w, -w), (a, -a), V_GEOMETRY, V_THETA, (l, l), THRESHOLD)
    np.testing.assert_allclose(sol.l_rate, [l_rate, l_rate], atol=1e-12)
    np.testing.assert_allclose(sol.l_accel, [l_accel, l_accel], atol=1e-12)
    assert sol.p3_rate[0] == pytest.approx(0.0, abs=1e-12)
    assert sol.p3_accel[0] == pytest.approx(0.0, abs=1e-12)
    assert sol.p3_rate[1] == pytest.approx((r * c1 - l * s1) * w + c1 * l_rate, abs=1e-12)


# --------------------------------------------------------------------------------------------------
# Property tests
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trajectory:
    """Smooth q(t) = q0 + amp * sin(freq * t + phase), q = (theta1, theta2, x_rl, y_rl)."""

    r: float
    q0: np.ndarray
    amp: np.ndarray
    freq: np.ndarray
    phase: np.ndarray

    def q(self, t: float, order: int = 0) -> np.ndarray:
        """The order-th time derivative of q at t (order 0, 1 or 2)."""
        arg = self.freq * t + self.phase
        if order == 0:
            return self.q0 + self.amp * np.sin(arg)
        if order == 1:
            return self.amp * self.freq * np.cos(arg)
        return -self.amp * self.freq**2 * np.sin(arg)

    def theta(self, t: float, order: int = 0) -> np.ndarray:
        """theta(t) or a derivative."""
        return self.q(t, order)[:2]

    def offset(self, t: float, order: int = 0) -> np.ndarray:
        """(x_rl, y_rl)(t) or a derivative."""
        return self.q(t, order)[2:]


finite = functools.partial(st.floats, allow_nan=False, allow_infinity=False)


@st.composite
def configurations(draw: st.DrawFn) -> tuple[float, np.ndarray, np.ndarray]:
    """(r_a, theta, offset) with |sin(theta1 - theta2)| >= sin 0.4 and non-overlapping arms."""
    r = draw(finite(0.01, 0.08))
    theta1 = draw(finite(-math.pi, math.pi))
    delta = draw(finite(0.4, math.pi - 0.4)) * draw(st.sampled_from([-1.0, 1.0]))
    dist, heading = draw(finite(0.2, 1.0)), draw(finite(-math.pi, math.pi))
    offset = dist * np.array([math.cos(heading), math.sin(heading)])
    return r, np.array([theta1, theta1 + delta]), offset


@st.composite
def trajectories(draw: st.DrawFn) -> Trajectory:
    """Smooth trajectories around a non-singular configuration (the margin stays >= 0.3)."""
    r, theta0, offset0 = draw(configurations())
    amp = np.array([draw(finite(-0.05, 0.05)) for _ in range(4)])
    freq = np.array([draw(finite(0.2, 4.0)) for _ in range(4)])
    phase = np.array([draw(finite(-math.pi, math.pi)) for _ in range(4)])
    return Trajectory(r, np.concatenate((theta0, offset0)), amp, freq, phase)


def _fd_first(f: Callable[[float], np.ndarray], h: float = FD_STEP_S) -> np.ndarray:
    """5-point central first derivative at t = 0, error O(h^4)."""
    return (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)


def _fd_second(f: Callable[[float], np.ndarray], h: float = FD_STEP_S) -> np.ndarray:
    """5-point central second derivative at t = 0, error O(h^4)."""
    return (-f(2 * h) + 16 * f(h) - 30 * f(0.0) + 16 * f(-h) - f(-2 * h)) / (12 * h * h)


def _lengths_along(tr: Trajectory) -> Callable[[float], np.ndarray]:
    """t -> eq. 11's l(t) along the trajectory."""
    return lambda t: km.link_lengths(tr.theta(t), tr.r, tr.offset(t))


@PROPERTY_SETTINGS
@given(configurations())
def test_both_branches_meet(config: tuple[float, np.ndarray, np.ndarray]) -> None:
    """Eq. 10: with l from eq. 11, p3 through the right arm equals p3 through the left arm."""
    r, theta, offset = config
    l = km.link_lengths(theta, r, offset)
    np.testing.assert_allclose(
        km.passive_joint_position(theta, l, r),
        km.passive_joint_position_left(theta, l, r, offset),
        atol=1e-12,
    )


@PROPERTY_SETTINGS
@given(trajectories())
def test_random_points_match_sympy_reference(tr: Trajectory) -> None:
    """The module equals the symbolic model at random non-singular moving states."""
    p = Point(tr.r, tr.theta(0.0), tr.theta(0.0, 1), tr.theta(0.0, 2), *(tr.offset(0.0, k) for k in range(3)))
    for name, value in _module_values(p).items():
        expected = reference()(name, p.r, *p.q())
        np.testing.assert_allclose(value, expected, rtol=1e-8, atol=1e-11, err_msg=name)


@PROPERTY_SETTINGS
@given(trajectories())
def test_link_rates_and_accelerations_match_finite_differences(tr: Trajectory) -> None:
    """Eqs. 15 and 18 equal 5-point differences of eq. 11 along theta(t), offset(t)."""
    lengths = _lengths_along(tr)
    theta, rate, accel = (tr.theta(0.0, k) for k in range(3))
    l = lengths(0.0)
    l_rate = km.link_rates(theta, rate, l, tr.r, tr.offset(0.0, 1))
    l_accel = km.link_accelerations(theta, rate, accel, l, l_rate, tr.r, tr.offset(0.0, 2))
    np.testing.assert_allclose(l_rate, _fd_first(lengths), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(l_accel, _fd_second(lengths), rtol=1e-5, atol=1e-6)


@PROPERTY_SETTINGS
@given(trajectories(), st.lists(finite(-0.5, 0.5), min_size=6, max_size=6))
def test_joint_velocity_and_acceleration_match_finite_differences(tr: Trajectory, c: list[float]) -> None:
    """Eqs. 14 and 17 equal differences of eq. 7 for any smooth theta(t), l(t) (no closure needed)."""

    def l_of(t: float) -> np.ndarray:
        return np.array([0.3 + c[0] * math.sin(2 * t + c[1]), 0.2 + c[2] * math.cos(3 * t + c[3])])

    def l_rate_of(t: float) -> np.ndarray:
        return np.array([2 * c[0] * math.cos(2 * t + c[1]), -3 * c[2] * math.sin(3 * t + c[3])])

    def l_accel_of(t: float) -> np.ndarray:
        return np.array([-4 * c[0] * math.sin(2 * t + c[1]), -9 * c[2] * math.cos(3 * t + c[3])])

    def p3(t: float) -> np.ndarray:
        return km.passive_joint_position(tr.theta(t), l_of(t), tr.r)

    theta, rate, accel = (tr.theta(0.0, k) for k in range(3))
    args = (theta, rate, l_of(0.0), l_rate_of(0.0))
    np.testing.assert_allclose(km.passive_joint_velocity(*args, tr.r), _fd_first(p3), atol=1e-8)
    p3_accel = km.passive_joint_acceleration(theta, rate, accel, *args[2:], l_accel_of(0.0), tr.r)
    np.testing.assert_allclose(p3_accel, _fd_second(p3), atol=1e-6)


@PROPERTY_SETTINGS
@given(trajectories())
def test_sliding_rate_is_derivative_of_sliding(tr: Trajectory) -> None:
    """Eq. 16 (and 19) equal differences of eq. 12 along a trajectory (moving arms included)."""
    lengths = _lengths_along(tr)
    theta_ref, l_ref = tr.theta(0.0) + 0.1, lengths(0.0) - 0.02

    def d(t: float) -> np.ndarray:
        return km.sliding_displacement(tr.theta(t), lengths(t), theta_ref, l_ref, tr.r)

    theta, rate, accel = (tr.theta(0.0, k) for k in range(3))
    l_rate = km.link_rates(theta, rate, lengths(0.0), tr.r, tr.offset(0.0, 1))
    l_accel = km.link_accelerations(theta, rate, accel, lengths(0.0), l_rate, tr.r, tr.offset(0.0, 2))
    np.testing.assert_allclose(km.sliding_rate(l_rate, rate, tr.r), _fd_first(d), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(km.sliding_acceleration(l_accel, accel, tr.r), _fd_second(d), rtol=1e-5, atol=1e-6)


@st.composite
def v_configurations(draw: st.DrawFn) -> tuple[float, np.ndarray, np.ndarray]:
    """(r_a, theta, offset) around the hanging V: both links clearly positive, well conditioned."""
    r = draw(finite(0.02, 0.08))
    theta = V_THETA + np.array([draw(finite(-0.3, 0.3)), draw(finite(-0.3, 0.3))])
    offset = np.array([draw(finite(-0.8, -0.4)), draw(finite(-0.1, 0.1))])
    return r, theta, offset


@PROPERTY_SETTINGS
@given(
    v_configurations(),
    st.tuples(finite(-0.1, 0.1), finite(-0.1, 0.1)).filter(lambda d: max(map(abs, d)) >= 1e-4),
)
def test_no_rolling_without_sliding(config: tuple[float, np.ndarray, np.ndarray], delta: tuple) -> None:
    """Conclusion 1, arms fixed: a change of the contact angles brings sliding at a contact."""
    r, theta_ref, offset = config
    l_ref = km.link_lengths(theta_ref, r, offset)
    theta = theta_ref + np.array(delta)
    l = km.link_lengths(theta, r, offset)
    assume(min(l_ref.min(), l.min()) > 0.05)
    d = km.sliding_displacement(theta, l, theta_ref, l_ref, r)
    assert np.abs(d).sum() > 1e-7


@PROPERTY_SETTINGS
@given(configurations())
def test_no_sliding_without_rolling(config: tuple[float, np.ndarray, np.ndarray]) -> None:
    """Conclusion 1, arms fixed: unchanged contact angles bring no sliding at all."""
    r, theta, offset = config
    l = km.link_lengths(theta, r, offset)
    d = km.sliding_displacement(theta.copy(), km.link_lengths(theta.copy(), r, offset), theta, l, r)
    np.testing.assert_array_equal(d, [0.0, 0.0])


SOLUTION_FIELDS = ("l", "l_rate", "l_accel", "d", "d_rate", "d_accel", "p3", "p3_rate", "p3_accel")


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_batch_equals_scalar(seed: int) -> None:
    """(N, 2) inputs give, row by row, the very numbers of each (2,) sample alone (bad rows too)."""
    rng = np.random.default_rng(seed)
    n = 12
    theta = V_THETA + rng.uniform(-0.4, 0.4, (n, 2))
    theta[3] = (1.0, 1.0)  # singular
    theta[5, 1] = np.nan  # non-finite input
    theta[7] = V_THETA - math.pi  # negative lengths
    rate, accel = rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, (n, 2))
    accel[9, 0] = np.inf
    offset = np.array([-0.6, 0.0]) + rng.uniform(-0.1, 0.1, (n, 2))
    off_rate, off_accel = rng.uniform(-0.1, 0.1, (n, 2)), rng.uniform(-0.5, 0.5, (n, 2))
    theta_ref, l_ref = V_THETA + rng.uniform(-0.1, 0.1, (n, 2)), rng.uniform(0.2, 0.4, (n, 2))
    args = (theta, rate, accel, V_GEOMETRY, theta_ref, l_ref, THRESHOLD, offset, off_rate, off_accel)
    batch = km.solve(*args)
    for i in range(n):
        one = km.solve(*(a[i] if isinstance(a, np.ndarray) else a for a in args))
        for name in (*SOLUTION_FIELDS, "q3", "flags", "singularity_margin"):
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(one, name), err_msg=name)


# --------------------------------------------------------------------------------------------------
# Validity
# --------------------------------------------------------------------------------------------------


def _solve_v(
    theta: object, rate: object = (0.2, -0.1), accel: object = (0.5, 0.3), **kw: object
) -> km.KinematicsSolution:
    """solve() on the V geometry with a fixed sliding reference."""
    geometry = kw.pop("geometry", V_GEOMETRY)
    return km.solve(theta, rate, accel, geometry, V_THETA, (0.3, 0.3), THRESHOLD, **kw)


def _assert_all_nan(sol: km.KinematicsSolution) -> None:
    """Every configuration number of an unusable sample is NaN."""
    for name in (*SOLUTION_FIELDS, "q3"):
        assert np.all(np.isnan(getattr(sol, name))), name


@pytest.mark.parametrize(
    "theta",
    [(1.0, 1.0), (1.0 + math.pi, 1.0), (0.3, 0.3 - math.pi), (2.5, 2.5 + 2.0 * math.pi)],
    ids=["equal", "plus_pi", "minus_pi", "plus_2pi"],
)
def test_singular_gives_flag_and_nan(theta: tuple[float, float]) -> None:
    """theta1 == theta2 (mod pi): SINGULAR and NaN everywhere (the margin stays as a diagnostic)."""
    sol = _solve_v(theta)
    assert int(sol.flags) == Validity.SINGULAR
    _assert_all_nan(sol)
    assert sol.singularity_margin < 1e-15


@pytest.mark.parametrize("branch", [0.0, math.pi])
def test_singularity_threshold_boundary(branch: float) -> None:
    """|sin(theta1 - theta2)| just below the threshold is SINGULAR, just above is not."""
    edge = math.asin(THRESHOLD)
    below = _solve_v((1.0 + branch + edge * (1 - 1e-9), 1.0))
    above = _solve_v((1.0 + branch + edge * (1 + 1e-9), 1.0), geometry=ArmGeometry(0.06, (-0.6, 0), (99, 99)))
    assert below.singularity_margin < THRESHOLD < above.singularity_margin
    assert int(below.flags) == Validity.SINGULAR
    _assert_all_nan(below)
    assert int(above.flags) & Validity.SINGULAR == 0
    assert np.all(np.isfinite(above.l))


@pytest.mark.parametrize(
    ("theta", "rate", "accel"),
    [
        ((np.nan, 1.0), (0.0, 0.0), (0.0, 0.0)),
        ((2.0, np.inf), (0.0, 0.0), (0.0, 0.0)),
        (V_THETA, (np.nan, 0.0), (0.0, 0.0)),
        (V_THETA, (0.0, 0.0), (0.0, -np.inf)),
    ],
    ids=["theta_nan", "theta_inf", "rate_nan", "accel_inf"],
)
def test_nonfinite_input_gives_flag_and_nan(theta: object, rate: object, accel: object) -> None:
    """Non-finite theta, theta' or theta'': NONFINITE_INPUT and NaN everywhere."""
    sol = _solve_v(theta, rate, accel)
    assert int(sol.flags) == Validity.NONFINITE_INPUT
    _assert_all_nan(sol)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"left_arm_offset_m": (np.nan, 0.0)},
        {"left_arm_offset_rate": (0.0, np.inf)},
        {"left_arm_offset_accel": (np.nan, 0.0)},
    ],
    ids=["offset", "offset_rate", "offset_accel"],
)
def test_nonfinite_offset_gives_flag_and_nan(kwargs: dict) -> None:
    """A non-finite live arm offset (or its rate/accel) is non-finite input, never a VALID NaN."""
    sol = _solve_v(V_THETA, **kwargs)
    assert int(sol.flags) == Validity.NONFINITE_INPUT
    _assert_all_nan(sol)


@pytest.mark.parametrize(
    ("links", "expected"),
    [
        ((0.2, 0.5), Validity.SLIPPING_OFF_1),
        ((0.5, 0.2), Validity.SLIPPING_OFF_2),
        ((0.3, 0.3), Validity.SLIPPING_OFF_1 | Validity.SLIPPING_OFF_2),
        ((0.31, 0.31), Validity.VALID),
    ],
)
def test_slipping_off_is_flagged_and_numbers_kept(links: tuple[float, float], expected: Validity) -> None:
    """l_i > a_i flags SLIPPING_OFF_i (l = 0.3024656 here); the numbers stay the geometric solution."""
    sol = _solve_v(V_THETA, geometry=ArmGeometry(0.06, (-0.6, 0.0), links))
    assert int(sol.flags) == expected
    np.testing.assert_array_equal(sol.l, km.link_lengths(V_THETA, 0.06, (-0.6, 0.0)))
    for name in (*SOLUTION_FIELDS, "q3"):
        assert np.all(np.isfinite(getattr(sol, name))), name
    assert not expected & Validity.unusable()


def test_negative_length_is_flagged_unusable() -> None:
    """The V turned by pi puts p3 behind both contacts: l < 0, NEGATIVE_LENGTH (unusable)."""
    sol = _solve_v(V_THETA - math.pi)
    assert np.all(sol.l < 0.0)
    assert int(sol.flags) == Validity.NEGATIVE_LENGTH
    assert int(sol.flags) & Validity.unusable()
    flags = km.validity_flags(V_THETA - (math.pi, 0.0), (-0.1, 0.2), (0.5, 0.5), THRESHOLD)
    assert int(flags) & Validity.NEGATIVE_LENGTH


def test_validity_flags_batch() -> None:
    """Per-sample flags for a mixed batch."""
    theta = np.array([V_THETA, (1.0, 1.0), (np.nan, 0.0), V_THETA])
    l = np.array([(0.3, 0.3), (0.3, 0.3), (0.3, 0.3), (0.6, -0.1)])
    flags = km.validity_flags(theta, l, (0.5, 0.5), THRESHOLD)
    expected = [
        0,
        Validity.SINGULAR,
        Validity.NONFINITE_INPUT,
        Validity.SLIPPING_OFF_1 | Validity.NEGATIVE_LENGTH,
    ]
    np.testing.assert_array_equal(flags, expected)


@pytest.mark.parametrize(
    ("radius", "offset", "links", "field"),
    [
        (0.0, (-0.6, 0.0), (0.5, 0.5), "arm_radius"),
        (-0.06, (-0.6, 0.0), (0.5, 0.5), "arm_radius"),
        (math.nan, (-0.6, 0.0), (0.5, 0.5), "arm_radius"),
        (math.inf, (-0.6, 0.0), (0.5, 0.5), "arm_radius"),
        (0.06, (-0.12, 0.0), (0.5, 0.5), "left_arm_offset"),  # touching: |offset| == 2 r_a
        (0.06, (0.05, 0.05), (0.5, 0.5), "left_arm_offset"),  # overlapping
        (0.06, (math.nan, 0.0), (0.5, 0.5), "left_arm_offset"),
        (0.06, (-0.6, 0.0, 0.0), (0.5, 0.5), "left_arm_offset"),
        (0.06, (-0.6, 0.0), (0.0, 0.5), "link_lengths"),
        (0.06, (-0.6, 0.0), (0.5, -0.1), "link_lengths"),
        (0.06, (-0.6, 0.0), (0.5, math.inf), "link_lengths"),
        (0.06, (-0.6, 0.0), (0.5,), "link_lengths"),
    ],
)
def test_bad_geometry_is_refused(radius: float, offset: tuple, links: tuple, field: str) -> None:
    """check_geometry and ArmGeometry raise ValueError naming the offending field."""
    with pytest.raises(ValueError, match=field):
        km.check_geometry(radius, offset, links)
    with pytest.raises(ValueError, match=field):
        ArmGeometry(radius, offset, links)


def test_good_geometry_is_accepted() -> None:
    """A sound geometry passes and the dataclass is immutable."""
    km.check_geometry(0.06, (-0.6, 0.0), (0.5, 0.5))
    with pytest.raises(AttributeError):
        V_GEOMETRY.arm_radius_m = 1.0  # type: ignore[misc]


@settings(max_examples=300, deadline=None)
@given(
    theta=arrays(np.float64, 2, elements=st.floats(-4.0, 4.0)),
    rates=arrays(np.float64, 4, elements=st.floats(-3.0, 3.0)),
    offset=arrays(np.float64, 6, elements=st.floats(-0.2, 0.2)),
    degenerate=st.sampled_from(["none", "singular", "nan_rate", "inf_offset"]),
)
def test_solve_one_equals_batch_solve(theta, rates, offset, degenerate) -> None:
    """The scalar fast path (the node's) gives the batch path's numbers, flags and NaNs exactly."""
    geometry = km.ArmGeometry(0.06, (-0.6, 0.0), (0.9, 0.8))
    theta_rate, theta_accel = rates[:2].copy(), rates[2:]
    live_offset = offset[:2] + np.array([-0.6, 0.0])
    if degenerate == "singular":
        theta = np.array([theta[0], theta[0] + np.pi])
    elif degenerate == "nan_rate":
        theta_rate[1] = np.nan
    elif degenerate == "inf_offset":
        live_offset = np.array([np.inf, 0.0])
    ref_theta, ref_l = np.array([2.0, 1.1]), np.array([0.3, 0.3])
    args = (theta, theta_rate, theta_accel, geometry, ref_theta, ref_l, 0.05, live_offset, offset[2:4], offset[4:])
    batch = km.solve(*args)
    one = km.solve_one(*(a.tolist() if isinstance(a, np.ndarray) else a for a in args))
    for name, expected in vars(batch).items():
        actual = getattr(one, name)
        assert np.shape(actual) == np.shape(expected), name
        np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-12, equal_nan=True, err_msg=name)
