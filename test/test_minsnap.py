"""Minimum-snap waypoint trajectories (quad_planner.minsnap).

Oracles independent of the closed-form (Richter) solver: an explicit
coefficient-space KKT solve of the same QP (Mellinger & Kumar's formulation),
Gauss-Legendre quadrature of the snap cost, and finite differences of samples.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from helpers_jit import load_interpreted
from quad_planner.minsnap import (MinSnapTrajectory, allocate_segment_times,
                                  solve_min_derivative)
from quad_planner.trajectories import TimeScaled, YawMode

W5 = np.array([[0, 0, -1], [1.5, 1.0, -1.6], [3.0, 0, -1], [1.5, -1.0, -0.5], [0, 0, -1.0]])
T4 = np.array([1.0, 1.5, 1.2, 1.3])


def quad_snap_cost(tr, n_gauss=12):
    """int |snap|^2 dt by Gauss-Legendre quadrature of sample() per segment."""
    x, wts = np.polynomial.legendre.leggauss(n_gauss)
    b = tr.breakpoints_s
    total = 0.0
    for t0, t1 in zip(b[:-1], b[1:]):
        tt = 0.5 * (t1 - t0) * x + 0.5 * (t1 + t0)
        total += 0.5 * (t1 - t0) * sum(w * np.sum(tr.sample(t).s_ned_mps4 ** 2)
                                       for w, t in zip(wts, tt))
    return total


def kkt_min_snap(points, Ts):
    """Mellinger-style QP in raw coefficients (unscaled time, degree 7 per segment):
    minimise sum int (p'''')^2 s.t. positions at both ends of every segment,
    derivatives 1..3 zero at the start / end, continuity of 1..3 at joints.
    Returns coefficient array (N, 8) with p_i(t) = sum c_k t^k, t in [0, T_i]."""
    N = len(Ts)
    n = 8
    Q = np.zeros((N * n, N * n))
    for i, T in enumerate(Ts):
        for a in range(4, n):
            for b in range(4, n):
                ca = math.factorial(a) / math.factorial(a - 4)
                cb = math.factorial(b) / math.factorial(b - 4)
                Q[i * n + a, i * n + b] = ca * cb * T ** (a + b - 7) / (a + b - 7)

    def drow(i, k, t):
        r = np.zeros(N * n)
        for j in range(k, n):
            r[i * n + j] = math.factorial(j) / math.factorial(j - k) * t ** (j - k)
        return r
    A, b = [], []
    for i, T in enumerate(Ts):
        A.append(drow(i, 0, 0.0))
        b.append(points[i])
        A.append(drow(i, 0, T))
        b.append(points[i + 1])
    for k in range(1, 4):
        A.append(drow(0, k, 0.0))
        b.append(0.0)
        A.append(drow(N - 1, k, Ts[-1]))
        b.append(0.0)
        for i in range(N - 1):
            A.append(drow(i, k, Ts[i]) - drow(i + 1, k, 0.0))
            b.append(0.0)
    A = np.array(A)
    b = np.array(b)
    K = np.block([[2 * Q, A.T], [A, np.zeros((len(A), len(A)))]])
    sol = np.linalg.solve(K, np.concatenate([np.zeros(N * n), b]))
    return sol[:N * n].reshape(N, n)


def test_passes_through_waypoints_and_rests_at_ends():
    tr = MinSnapTrajectory(W5, T4)
    for b, w in zip(tr.breakpoints_s, W5):
        np.testing.assert_allclose(tr.sample(b).p_ned_m, w, atol=1e-12)
    for t in (0.0, tr.duration_s):
        s = tr.sample(t)
        for v in (s.v_ned_mps, s.a_ned_mps2, s.j_ned_mps3):
            np.testing.assert_allclose(v, 0.0, atol=1e-10)
    assert tr.duration_s == pytest.approx(T4.sum())


def test_matches_coefficient_space_kkt_solution():
    tr = MinSnapTrajectory(W5, T4)
    for axis in range(3):
        C = kkt_min_snap(W5[:, axis], T4)
        for i, (t0, T) in enumerate(zip(tr.breakpoints_s[:-1], T4)):
            for tau in (0.1, 0.37, 0.8):
                t = tau * T
                p_ref = np.polyval(C[i, ::-1], t)
                snap_ref = np.polyval(np.polyder(C[i, ::-1], 4), t)
                s = tr.sample(t0 + t)
                assert s.p_ned_m[axis] == pytest.approx(p_ref, abs=1e-9)
                assert s.s_ned_mps4[axis] == pytest.approx(snap_ref, rel=1e-7, abs=1e-7)


def test_continuous_up_to_snap_and_beyond_at_interior_waypoints():
    tr = MinSnapTrajectory(W5, T4)
    # one-sided limits of derivatives 0..6 from the two neighbouring polynomials
    for i, b in enumerate(tr.breakpoints_s[1:-1]):
        for k in range(7):
            left = tr.poly.derivative(b, k, segment=i)
            right = tr.poly.derivative(b, k, segment=i + 1)
            scale = max(1.0, np.max(np.abs(left)))
            np.testing.assert_allclose(left, right, atol=1e-9 * scale, err_msg=f'k={k}')
    # and through the public sample(): p..s change by O(eps) across each waypoint
    eps = 1e-6
    for b in tr.breakpoints_s[1:-1]:
        lo, hi = tr.sample(b - eps), tr.sample(b + eps)
        for name in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4'):
            assert np.max(np.abs(getattr(hi, name) - getattr(lo, name))) < 1e-3, name


def test_a_lower_derivative_order_is_not_snap_continuous():
    # Control for the continuity test: minimum-jerk (r = 3, quintic) pieces are
    # continuous only up to the 4th derivative, so snap jumps.
    pp = solve_min_derivative(W5, T4, r=3)
    jumps = [np.max(np.abs(pp.derivative(b, 5, i) - pp.derivative(b, 5, i + 1)))
             for i, b in enumerate(pp.breaks_s[1:-1])]
    assert max(jumps) > 1e-3


def test_snap_cost_matches_quadrature_and_beats_perturbed_alternatives():
    tr = MinSnapTrajectory(W5, T4)
    J = tr.snap_cost()
    assert J == pytest.approx(quad_snap_cost(tr), rel=1e-9)
    rng = np.random.default_rng(3)
    for _ in range(5):
        # a feasible alternative: same waypoints and boundary conditions, but with the
        # interior velocities / accelerations / jerks perturbed
        pp = _segments_with_interior_derivs(W5, T4, rng.normal(0, 0.3, (3, 3, 3)))
        assert pp.cost(4) > J
    # and a degree-8 perturbation that keeps derivatives 0..3 at every joint
    alt = _bump_cost(tr, 0.05)
    assert alt > J


def _segments_with_interior_derivs(P, Ts, d):
    """Piecewise 7th-order polynomial with given interior derivatives d (N-1, 3, 3)
    (k = 1..3), waypoint positions and rest at the ends (a feasible, suboptimal
    alternative), built directly from the Hermite endpoint conditions."""
    from quad_planner.minsnap import PiecewisePolynomial
    N = len(Ts)
    derivs = np.zeros((N + 1, 4, 3))
    derivs[:, 0] = P
    derivs[1:-1, 1:] = d
    coefs = np.zeros((N, 8, 3))
    for i, T in enumerate(Ts):
        A = np.zeros((8, 8))
        for k in range(4):
            A[k, k] = math.factorial(k)
            for j in range(k, 8):
                A[4 + k, j] = math.factorial(j) / math.factorial(j - k)
        rhs = np.vstack([derivs[i] * (T ** np.arange(4))[:, None],
                         derivs[i + 1] * (T ** np.arange(4))[:, None]])
        coefs[i] = np.linalg.solve(A, rhs)
    return PiecewisePolynomial(Ts, coefs)


def _bump_cost(tr, eps):
    """Snap cost (quadrature) of p + eps * tau^4 (1 - tau)^4 on every segment:
    vanishes with derivatives 0..3 at the joints, so it is still feasible."""
    x, wts = np.polynomial.legendre.leggauss(12)
    b = tr.breakpoints_s
    bump4 = np.polyder(np.poly1d([1, 0, 0, 0, 0]) * np.poly1d([-1, 1]) ** 4, 4)
    total = 0.0
    for t0, t1 in zip(b[:-1], b[1:]):
        T = t1 - t0
        tau = 0.5 * x + 0.5
        for w, u in zip(wts, tau):
            s = tr.sample(t0 + u * T).s_ned_mps4 + eps * bump4(u) / T ** 4
            total += 0.5 * T * w * np.sum(s ** 2)
    return total


def test_given_start_and_end_derivatives_are_met():
    v0, a0, j0 = np.array([1.0, -0.5, 0.2]), np.array([0.5, 2.0, -1.0]), np.array([3.0, 0, 0])
    v1 = np.array([0.0, 0.7, 0.0])
    tr = MinSnapTrajectory(W5, T4, start_vel_ned_mps=v0, start_acc_ned_mps2=a0,
                           start_jerk_ned_mps3=j0, end_vel_ned_mps=v1)
    s = tr.sample(0.0)
    np.testing.assert_allclose(s.v_ned_mps, v0, atol=1e-10)
    np.testing.assert_allclose(s.a_ned_mps2, a0, atol=1e-10)
    np.testing.assert_allclose(s.j_ned_mps3, j0, atol=1e-9)
    np.testing.assert_allclose(tr.sample(tr.duration_s).v_ned_mps, v1, atol=1e-10)
    free = MinSnapTrajectory(W5, T4, end_free=True)
    assert free.snap_cost() < MinSnapTrajectory(W5, T4).snap_cost()
    np.testing.assert_allclose(free.sample(free.duration_s).p_ned_m, W5[-1], atol=1e-12)


def test_replan_from_current_sample_is_continuous():
    tr = MinSnapTrajectory(W5, T4, yaw=[0.0, 1.0, 2.0, 1.0, 0.0])
    cur = tr.sample(1.7)
    new = MinSnapTrajectory.replan_from(cur, [[2.0, 2.0, -1.0], [0.0, 0.0, -1.0]], [2.0, 2.0],
                                        yaw=[0.5, 0.0])
    s = new.sample(0.0)
    for name in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3'):
        np.testing.assert_allclose(getattr(s, name), getattr(cur, name), atol=1e-9)
    assert s.yaw_rad == pytest.approx(cur.yaw_rad, abs=1e-12)
    assert s.yaw_rate_radps == pytest.approx(cur.yaw_rate_radps, abs=1e-9)
    assert s.yaw_acc_radps2 == pytest.approx(cur.yaw_acc_radps2, abs=1e-9)
    # default: keep the current yaw, continuously (rate and acceleration too)
    keep = MinSnapTrajectory.replan_from(cur, [[0.0, 0.0, -1.0]], [2.0])
    k0 = keep.sample(0.0)
    assert (k0.yaw_rad, k0.yaw_rate_radps) == pytest.approx((cur.yaw_rad, cur.yaw_rate_radps),
                                                            abs=1e-9)
    assert keep.sample(2.0).yaw_rad == pytest.approx(cur.yaw_rad, abs=1e-9)


def test_trapezoid_time_allocation():
    W = np.array([[0, 0, 0], [4.0, 0, 0], [4.0, 0.5, 0], [4.0, 0.5, 0]])
    T = allocate_segment_times(W, v_max_mps=2.0, a_max_mps2=1.0, min_segment_s=0.1)
    # 4 m >= v^2/a = 4 m: cruise: d/v + v/a = 2 + 2; 0.5 m: triangle 2 sqrt(d/a)
    np.testing.assert_allclose(T, [4.0, 2.0 * math.sqrt(0.5), 0.1])


def test_refined_times_meet_the_limits():
    tr = MinSnapTrajectory(W5, v_max_mps=2.0, a_max_mps2=4.0)
    t = np.linspace(0, tr.duration_s, 4001)
    vmax = max(np.linalg.norm(tr.sample(x).v_ned_mps) for x in t)
    amax = max(np.linalg.norm(tr.sample(x).a_ned_mps2) for x in t)
    assert vmax <= 2.0 * 1.01 and amax <= 4.0 * 1.01
    assert vmax >= 2.0 * 0.98 or amax >= 4.0 * 0.98          # tight: one limit is reached
    coarse = MinSnapTrajectory(W5, v_max_mps=2.0, a_max_mps2=4.0, refine_times=False)
    np.testing.assert_allclose(coarse.segment_times_s,
                               allocate_segment_times(W5, 2.0, 4.0))


def test_time_scaled_resolve_equals_time_scaling():
    tr = MinSnapTrajectory(W5, T4, yaw=[0.0, 1.0, 2.0, 1.0, 0.0])
    a, b = tr.time_scaled(1.7), TimeScaled(tr, 1.7)
    for t in np.linspace(0, a.duration_s, 17):
        sa, sb = a.sample(t), b.sample(t)
        for name in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4'):
            np.testing.assert_allclose(getattr(sa, name), getattr(sb, name), atol=1e-9)
        assert sa.yaw_rate_radps == pytest.approx(sb.yaw_rate_radps, abs=1e-9)


def test_yaw_waypoints_unwrapped_and_hit():
    W = np.array([[0, 0, -1], [1, 0, -1], [2, 0, -1.0]])
    tr = MinSnapTrajectory(W, [1.0, 1.0], yaw=[3.0, -3.0, 3.0])
    for b, y in zip(tr.breakpoints_s, [3.0, -3.0, 3.0]):
        assert math.cos(tr.sample(b).yaw_rad - y) == pytest.approx(1.0, abs=1e-12)
    # shortest way: through pi (|yaw| stays near pi), never through 0
    ys = [tr.sample(t).yaw_rad for t in np.linspace(0, 2, 201)]
    assert min(abs(y) for y in ys) > 2.9
    for t in (0.0, 2.0):
        assert tr.sample(t).yaw_rate_radps == pytest.approx(0.0, abs=1e-12)


def test_yaw_modes():
    spin = MinSnapTrajectory(W5, T4, yaw=YawMode.spin(1.0))
    # spin: turns rate * duration in total, at rest at both ends
    y = np.unwrap([spin.sample(t).yaw_rad for t in np.linspace(0, spin.duration_s, 501)])
    assert y[-1] - y[0] == pytest.approx(spin.duration_s, rel=1e-9)
    fv = MinSnapTrajectory(W5, T4, yaw='follow_velocity')
    for t in (0.4, 1.9, 3.3):
        s = fv.sample(t)
        assert s.yaw_rad == pytest.approx(math.atan2(s.v_ned_mps[1], s.v_ned_mps[0]), abs=1e-12)
    # at rest at t = 0 the heading is the limit direction (of the snap there)
    s0 = fv.sample(0.0)
    d = fv.sample(1e-3).v_ned_mps
    assert math.cos(s0.yaw_rad - math.atan2(d[1], d[0])) > 0.999


def test_validation_errors_state_shapes():
    with pytest.raises(ValueError, match=r'\(N\+1, 3\)'):
        MinSnapTrajectory(np.zeros((3, 2)), [1, 1])
    with pytest.raises(ValueError, match=r'\(2,\)'):
        MinSnapTrajectory(W5[:3], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match='finite'):
        MinSnapTrajectory([[0, 0, 0], [1, np.nan, 0]], [1.0])
    with pytest.raises(ValueError, match='> 0'):
        MinSnapTrajectory(W5[:2], [0.0])
    with pytest.raises(ValueError, match=r'\(3,\)'):
        MinSnapTrajectory(W5, T4, start_vel_ned_mps=[1, 2])
    with pytest.raises(ValueError, match=r'\(5,\)'):
        MinSnapTrajectory(W5, T4, yaw=[0.0, 1.0])
    with pytest.raises(ValueError, match='segment_times_s'):
        MinSnapTrajectory(W5)
    with pytest.raises(ValueError, match='finite scalar'):
        MinSnapTrajectory(W5, T4).sample(float('nan'))


waypoint_sets = st.integers(2, 6).flatmap(lambda n: st.tuples(
    st.lists(st.tuples(*[st.floats(-5, 5)] * 3), min_size=n, max_size=n),
    st.lists(st.floats(0.3, 3.0), min_size=n - 1, max_size=n - 1)))


@settings(max_examples=40)
@given(waypoint_sets, st.integers(0, 2**31 - 1))
def test_property_random_waypoints(data, seed):
    W, Ts = np.array(data[0]), np.array(data[1])
    tr = MinSnapTrajectory(W, Ts)
    scale = 1.0 + np.max(np.abs(W))
    for b, w in zip(tr.breakpoints_s, W):
        np.testing.assert_allclose(tr.sample(b).p_ned_m, w, atol=1e-9 * scale)
    for t in (0.0, tr.duration_s):
        s = tr.sample(t)
        np.testing.assert_allclose(np.concatenate([s.v_ned_mps, s.a_ned_mps2]), 0.0,
                                   atol=1e-8 * scale)
    for i, b in enumerate(tr.breakpoints_s[1:-1]):
        for k in range(5):
            left = tr.poly.derivative(b, k, segment=i)
            right = tr.poly.derivative(b, k, segment=i + 1)
            tol = 1e-7 * max(1.0, np.max(np.abs(left)), np.max(np.abs(right)))
            np.testing.assert_allclose(left, right, atol=tol)
    if len(W) > 2:
        rng = np.random.default_rng(seed)
        alt = _segments_with_interior_derivs(W, Ts, rng.normal(0, 0.2, (len(W) - 2, 3, 3)))
        assert alt.cost(4) >= tr.snap_cost() * (1 - 1e-9)


# ---------------------------------------------------------------------------
# the kernels (quad_planner._kernels, issue 8): compiled = interpreted
# ---------------------------------------------------------------------------

from quad_core.jit import JIT_ENABLED  # noqa: E402
from quad_planner import _kernels as K  # noqa: E402

needs_jit = pytest.mark.skipif(not JIT_ENABLED, reason='numba off: only the interpreted kernel')


KI = load_interpreted('quad_planner._kernels')


def _lists(args):
    return [np.asarray(a).tolist() if isinstance(a, np.ndarray) else a for a in args]


yaw_specs = st.sampled_from([None, 0.7, 'follow_velocity', YawMode.follow_velocity(0.3),
                             YawMode.spin(0.4), 'per-waypoint'])


@needs_jit
@settings(max_examples=60)
@given(waypoint_sets, yaw_specs, st.sampled_from([3, 4]), st.lists(st.floats(-0.5, 12.0),
                                                                   min_size=1, max_size=8))
def test_compiled_and_interpreted_minsnap_kernels_agree(data, yaw, yaw_order, times):
    """minsnap_sample and pp_eval compiled (arrays) and as plain Python (lists): the
    same buffers bit for bit; sample() is that buffer."""
    W, Ts = np.array(data[0]), np.array(data[1])
    if yaw == 'per-waypoint':
        yaw = np.linspace(-3.0, 3.0, len(W))
    tr = MinSnapTrajectory(W, Ts, yaw=yaw, yaw_order=yaw_order)
    times = list(times) + list(tr.breakpoints_s)
    for t in times:
        b1, b2 = np.full((6, 3), np.nan), np.full((6, 3), np.nan)
        K.minsnap_sample(*tr._params(), t, b1)
        KI.minsnap_sample(*_lists(tr._params()), t, b2)
        assert np.array_equal(b1, b2)
        s = tr.sample(t)
        assert np.array_equal(np.array([s.p_ned_m, s.v_ned_mps, s.a_ned_mps2, s.j_ned_mps3,
                                        s.s_ned_mps4]), b1[:5])
        assert [s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2] == b1[5].tolist()
        o1, o2 = np.zeros((9, 3)), np.zeros((9, 3))
        K.pp_eval(*tr.poly._kargs, t, 0, 8, -1, o1)
        KI.pp_eval(*_lists(tr.poly._kargs), t, 0, 8, -1, o2)
        assert np.array_equal(o1, o2)
        assert np.array_equal(o1[:5], b1[:5]) and not o1[8:].any()     # degree 7: 8th is 0


def test_polynomial_evaluation_forms_agree():
    """derivative, derivatives and derivative_array are the same kernel: equal rows;
    ``segment`` is checked like a sequence index."""
    tr = MinSnapTrajectory(W5, T4, yaw='follow_velocity')
    p = tr.poly
    times = np.concatenate([np.linspace(-0.3, p.duration_s + 0.3, 57), p.breaks_s])
    for k in range(9):
        arr = p.derivative_array(times, k)
        for t, row in zip(times, arr):
            assert np.array_equal(row, p.derivative(t, k))
    for t in times:
        assert np.array_equal(p.derivatives(t, 4), np.array([p.derivative(t, k) for k in range(5)]))
    assert np.array_equal(p.derivative(1.0, 2, segment=-1), p.derivative(1.0, 2, segment=3))
    with pytest.raises(IndexError):
        p.derivative(1.0, 2, segment=4)
