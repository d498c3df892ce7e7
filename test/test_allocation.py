"""quad_control.allocation: exact when feasible, priorities when saturated, never NaN.

Oracles: the forward mixer (VehicleParams.wrench_from_rotor_speeds) and, for the
"largest yaw that fits" property, scipy's linear programme over the squared speeds.
"""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from helpers_jit import load_interpreted
from quad_control.allocation import AllocationCounters, Allocator, allocate
from quad_core.vehicle import load_vehicle

VEHICLES = {name: load_vehicle(name) for name in ('crazyflie', 'x500')}
names = st.sampled_from(sorted(VEHICLES))
unit = st.floats(0.0, 1.0)


def box(v):
    return v.rotor_speed_min_radps ** 2, v.rotor_speed_max_radps ** 2


def assert_in_limits(v, w):
    assert np.all(np.isfinite(w))
    assert np.all(w >= v.rotor_speed_min_radps - 1e-9)
    assert np.all(w <= v.rotor_speed_max_radps + 1e-9)


def lp_max_yaw(v, T, tx, ty, sign):
    """Largest sign*tau_z reachable with [T, tx, ty] kept exactly (scipy LP on w^2)."""
    lo, hi = box(v)
    # Scaled so HiGHS' absolute tolerances mean something: x = w^2 / hi, rows of order 1.
    A = v.mixer[:3] * hi
    rs = np.abs(A).max(axis=1)
    res = linprog(-sign * v.mixer[3] * hi, A_eq=A / rs[:, None],
                  b_eq=np.array([T, tx, ty]) / rs, bounds=[(lo / hi, 1.0)] * 4, method='highs')
    assert res.status == 0, res.message
    return sign * float(v.mixer[3] @ res.x * hi)


@given(names, st.lists(unit, min_size=4, max_size=4))
def test_feasible_wrench_is_reproduced_exactly(name, frac):
    v = VEHICLES[name]
    lo, hi = v.rotor_speed_min_radps, v.rotor_speed_max_radps
    w_true = lo + np.array(frac) * (hi - lo)
    W = v.wrench_from_rotor_speeds(w_true)
    r = allocate(v, W)
    np.testing.assert_allclose(r.rotor_speeds_radps, w_true, rtol=0, atol=1e-6 * hi)
    scale = np.abs(v.mixer).max(axis=1) * hi ** 2
    np.testing.assert_allclose(r.wrench_achieved, W, rtol=0, atol=1e-10 * scale.max())
    assert np.all(np.abs(v.wrench_from_rotor_speeds(r.rotor_speeds_radps) - W) <= 1e-9 * scale)
    assert not r.saturated and r.yaw_scale == 1.0 and r.n_negative_sq == 0


@given(names, st.lists(unit, min_size=4, max_size=4), st.floats(1.05, 50.0),
       st.sampled_from([-1.0, 1.0]))
def test_saturation_drops_yaw_first(name, frac, factor, sign):
    """Thrust and roll/pitch that fit with zero yaw are kept exactly; the yaw torque
    is cut to the largest value that fits (LP oracle), same sign."""
    v = VEHICLES[name]
    lo, hi = box(v)
    w2 = lo + np.array(frac) * (hi - lo)
    T, tx, ty, _ = v.mixer @ w2
    # Only cases where zero yaw fits are about "yaw first" (else roll/pitch scales too).
    if np.any(v.rotor_speeds_sq_from_wrench([T, tx, ty, 0.0]) < lo - 1e-9 * hi) or \
            np.any(v.rotor_speeds_sq_from_wrench([T, tx, ty, 0.0]) > hi * (1 + 1e-9)):
        return
    yaw_max = lp_max_yaw(v, T, tx, ty, sign)
    if sign * yaw_max <= 1e-12:
        return
    tz = factor * yaw_max   # beyond what fits
    r = allocate(v, [T, tx, ty, tz])
    assert_in_limits(v, r.rotor_speeds_radps)
    Wa = v.wrench_from_rotor_speeds(r.rotor_speeds_radps)
    np.testing.assert_allclose(Wa[:3], [T, tx, ty], rtol=1e-9, atol=1e-12 * v.max_thrust_n)
    assert not r.thrust_clamped and r.rollpitch_scale == 1.0
    assert r.yaw_scale < 1.0
    np.testing.assert_allclose(Wa[3], yaw_max, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(Wa[3], r.yaw_scale * tz, rtol=1e-9)


@given(names, st.floats(0.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0),
       st.floats(-1.0, 1.0), st.floats(1.0, 100.0))
def test_rollpitch_scaled_with_direction_kept_and_thrust_kept(name, tf, a, b, c, mag):
    v = VEHICLES[name]
    lo, hi = box(v)
    T = 4 * v.k_f * (lo + tf * (hi - lo))        # a torque-free feasible thrust
    arm_tau = v.k_f * hi * 0.2                    # torque scale of this airframe
    tau = np.array([a, b, c]) * arm_tau * mag
    r = allocate(v, [T, *tau])
    assert_in_limits(v, r.rotor_speeds_radps)
    Wa = v.wrench_from_rotor_speeds(r.rotor_speeds_radps)
    assert not r.thrust_clamped
    np.testing.assert_allclose(Wa[0], T, rtol=1e-9, atol=1e-12)
    # Roll/pitch: same direction, scaled by rollpitch_scale.
    np.testing.assert_allclose(Wa[1:3], r.rollpitch_scale * tau[:2],
                               rtol=1e-7, atol=1e-9 * arm_tau)
    np.testing.assert_allclose(Wa[3], r.yaw_scale * tau[2], rtol=1e-7, atol=1e-9 * arm_tau)
    if r.rollpitch_scale < 1.0:
        # Scaled only as far as needed: some rotor sits on a limit (active constraint)
        # with zero yaw already, so no larger factor fits.
        w2 = v.rotor_speeds_sq_from_wrench([T, *(r.rollpitch_scale * tau[:2]), 0.0])
        assert min(w2.min() - lo, hi - w2.max()) <= 1e-9 * hi


@pytest.mark.parametrize('name', sorted(VEHICLES))
def test_thrust_clamped_into_limits(name):
    v = VEHICLES[name]
    r = allocate(v, [3.0 * v.max_thrust_n, 0.0, 0.0, 0.0])
    assert r.thrust_clamped
    np.testing.assert_allclose(r.rotor_speeds_radps, v.rotor_speed_max_radps, rtol=1e-12)
    r = allocate(v, [-v.weight_n, 0.0, 0.0, 0.0])
    assert r.thrust_clamped and r.n_negative_sq == 4
    np.testing.assert_allclose(r.rotor_speeds_radps, v.rotor_speed_min_radps, atol=1e-9)


big = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=300)
@given(names, big, big, big, big)
def test_never_nan_and_always_in_limits(name, T, tx, ty, tz):
    v = VEHICLES[name]
    r = allocate(v, [T, tx, ty, tz])
    assert_in_limits(v, r.rotor_speeds_radps)
    assert np.all(np.isfinite(r.wrench_achieved))
    assert 0.0 <= r.rollpitch_scale <= 1.0 and 0.0 <= r.yaw_scale <= 1.0
    assert r.n_clipped == 0   # the box search itself stays inside, clipping is rounding only


@pytest.mark.parametrize('bad', [[np.nan, 0, 0, 0], [0, np.inf, 0, 0], [1, 2, 3], [[1, 2, 3, 4]]])
def test_bad_wrench_raises(bad):
    v = VEHICLES['crazyflie']
    with pytest.raises(ValueError, match=r'wrench must be 4 finite'):
        allocate(v, bad)
    with pytest.raises(ValueError, match=r'wrench must be 4 finite'):
        Allocator(v)(bad)


def test_counters_count_negative_squares_and_saturation():
    v = VEHICLES['crazyflie']
    a = Allocator(v)
    W_hover = [v.weight_n, 0.0, 0.0, 0.0]
    a(W_hover)
    assert a.counters == AllocationCounters(calls=1)
    # A large roll torque at low thrust: the unconstrained inverse has two negative
    # squared speeds (the rotors on one side).
    W_roll = [0.2 * v.weight_n, 5e-3, 0.0, 0.0]
    n_neg = int(np.sum(v.rotor_speeds_sq_from_wrench(W_roll) < 0))
    assert n_neg == 2
    r = a(W_roll)
    assert r.n_negative_sq == n_neg and r.rollpitch_scale < 1.0
    assert np.all(np.isfinite(r.rotor_speeds_radps))
    # Pure large yaw at hover: yaw reduced, nothing else (also two negative squares).
    W_yaw = np.array([v.weight_n, 0.0, 0.0, 2e-2])
    n_neg_yaw = int(np.sum(v.rotor_speeds_sq_from_wrench(W_yaw) < 0))
    assert n_neg_yaw == 2
    r = a(W_yaw)
    assert r.yaw_scale < 1.0 and r.rollpitch_scale == 1.0 and not r.thrust_clamped
    c = a.counters
    assert (c.calls, c.negative_sq_rotors, c.negative_sq_calls) == (3, 4, 2)
    assert (c.rollpitch_scaled, c.yaw_reduced, c.thrust_clamped) == (1, 1, 0)
    a([0.5 * v.weight_n, 0.0, 0.0, 0.0])   # feasible: counts only the call
    a(W_roll)
    assert a.counters.negative_sq_rotors == 6 and a.counters.negative_sq_calls == 3
    assert a.counters.calls == 5 and a.counters.clipped_rotors == 0
    a.reset_counters()
    assert a.counters == AllocationCounters()


def test_uses_the_shared_mixer():
    """A vehicle with a different geometry gets a different allocation: the allocator
    has no mixer of its own."""
    import dataclasses
    v = VEHICLES['crazyflie']
    v2 = dataclasses.replace(v, rotor_pos_frd_m=v.rotor_pos_frd_m * 2.0)
    W = [v.weight_n, 2e-5, -1e-5, 1e-6]
    w1, w2 = allocate(v, W).rotor_speeds_radps, allocate(v2, W).rotor_speeds_radps
    np.testing.assert_allclose(v.wrench_from_rotor_speeds(w1), W, rtol=1e-9)
    np.testing.assert_allclose(v2.wrench_from_rotor_speeds(w2), W, rtol=1e-9)
    assert not np.allclose(w1, w2)


# ---------------------------------------------------------------------------
# the compiled kernel (quad_control._kernels, issue 8)
# ---------------------------------------------------------------------------

from quad_control import _kernels as K   # noqa: E402
from quad_core.jit import JIT_ENABLED   # noqa: E402


KI = load_interpreted('quad_control._kernels')


@pytest.mark.skipif(not JIT_ENABLED, reason='numba off: only the interpreted kernel')
@settings(max_examples=300)
@given(names, st.floats(-0.3, 1.5), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1),
       st.floats(-4, 1))
def test_compiled_and_interpreted_allocation_agree(name, tf, a, b, c, log_mag):
    """allocate_wrench compiled and as plain Python (lists): same speeds, wrench,
    scales and counts, to 1e-12 of their scale."""
    v = VEHICLES[name]
    W = np.array([tf * v.max_thrust_n, *(np.array([a, b, c]) * v.k_f
                                          * v.rotor_speed_max_radps ** 2 * 10.0 ** log_mag)])
    lo, hi = box(v)
    o1, o2 = np.zeros(K.N_A), np.zeros(K.N_A)
    c1, c2 = np.zeros(K.N_COUNTERS, dtype=np.int64), [0] * K.N_COUNTERS
    K.allocate_wrench(W, v.mixer_inv, v.mixer, lo, hi, o1, c1)
    KI.allocate_wrench(W.tolist(), v.mixer_inv.tolist(), v.mixer.tolist(), lo, hi, o2, c2)
    for s in (slice(K.A_W, K.A_W + 4), slice(K.A_WRENCH, K.A_WRENCH + 4)):
        np.testing.assert_allclose(o1[s], o2[s], rtol=0,
                                   atol=1e-12 * max(1.0, float(np.abs(o2[s]).max())))
    np.testing.assert_allclose(o1[K.A_THRUST_CLAMPED:], o2[K.A_THRUST_CLAMPED:], rtol=0,
                               atol=1e-12)
    assert c1.tolist() == c2


def test_result_types():
    v = VEHICLES['crazyflie']
    for W in ([v.weight_n, 0.0, 0.0, 0.0], [0.2 * v.weight_n, 5e-3, 0.0, 2e-2]):
        r = allocate(v, W)
        assert type(r.thrust_clamped) is bool
        assert type(r.rollpitch_scale) is float and type(r.yaw_scale) is float
        assert type(r.n_negative_sq) is int and type(r.n_clipped) is int
        assert r.rotor_speeds_radps.shape == (4,) and r.wrench_achieved.shape == (4,)
    a = Allocator(v)
    a(W)
    assert all(type(x) is int for x in dataclasses.astuple(a.counters))


def test_controller_allocates_like_the_allocator():
    """The allocation inside the controller's kernel is allocate() on the wrench it
    asked for (same speeds, achieved wrench and scales, bit for bit) and its counters
    are an Allocator's over the same wrenches, saturated or not."""
    from quad_control.se3 import SE3Controller
    from quad_core.types import Setpoint, TrajectorySample, VehicleState
    rng = np.random.default_rng(5)
    for name, v in VEHICLES.items():
        ctrl = SE3Controller(v)
        ref = Allocator(v)
        wh = v.hover_rotor_speed_radps
        for k in range(60):
            sc = (0.01, 1.0, 5.0)[k % 3]
            q = np.r_[1.0, rng.normal(size=3) * 0.3 * sc]
            st_ = VehicleState(rng.normal(size=3) * sc, rng.normal(size=3) * sc,
                               q / np.linalg.norm(q), rng.normal(size=3) * 2 * sc,
                               np.full(4, wh))
            z = np.zeros(3)
            sp = Setpoint(TrajectorySample(0.0, z, z, z, z, z, 0.0, 0.0, 0.0),
                          np.array([1.0, 0, 0, 0]), z, z, v.weight_n, z, np.full(4, wh))
            ctrl.update(0.002 * k, st_, sp)
            o = ctrl.last_output
            r = ref([o.thrust_n, *o.torque_frd_nm])
            np.testing.assert_array_equal(o.rotor_speeds_alloc_radps, r.rotor_speeds_radps)
            np.testing.assert_array_equal(o.wrench_achieved, r.wrench_achieved)
            assert (o.thrust_clamped, o.rollpitch_scale, o.yaw_scale) == \
                (r.thrust_clamped, r.rollpitch_scale, r.yaw_scale)
            assert_in_limits(v, o.rotor_speeds_alloc_radps)
        assert ctrl.counters == ref.counters
        assert ref.counters.rollpitch_scaled > 0 and ref.counters.calls == 60
        ctrl.reset_counters()
        assert ctrl.counters == AllocationCounters()
