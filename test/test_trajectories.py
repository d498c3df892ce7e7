"""Closed-form trajectory shapes (quad_planner.trajectories): analytic derivatives
against finite differences, the figure-8 reference case, ramps, yaw modes."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from helpers_jit import load_interpreted
from quad_planner.trajectories import (Circle, Figure8, Helix, Hover, Line, TakeoffLand,
                                       TimeScaled, TrajectorySequence, YawMode)

NAMES = ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4')


def check_derivatives(tr, times, h=1e-4, rtol=1e-5):
    """Each of v, a, j, s (and yaw rate, yaw acc) equals the central difference of
    the one below it."""
    for t in times:
        lo, mid, hi = tr.sample(t - h), tr.sample(t), tr.sample(t + h)
        for k in range(4):
            fd = (getattr(hi, NAMES[k]) - getattr(lo, NAMES[k])) / (2 * h)
            an = getattr(mid, NAMES[k + 1])
            scale = 1.0 + np.max(np.abs(an))
            np.testing.assert_allclose(an, fd, atol=rtol * scale,
                                       err_msg=f'{type(tr).__name__} {NAMES[k + 1]} t={t}')
        dyaw = math.remainder(hi.yaw_rad - lo.yaw_rad, 2 * math.pi) / (2 * h)
        assert mid.yaw_rate_radps == pytest.approx(dyaw, abs=rtol * (1 + abs(dyaw)))
        ddyaw = (hi.yaw_rate_radps - lo.yaw_rate_radps) / (2 * h)
        assert mid.yaw_acc_radps2 == pytest.approx(ddyaw, abs=rtol * (1 + abs(ddyaw)))


SHAPES = [
    Circle([1, 2, -3], 1.5, 1.2, phase0_rad=0.3, yaw=YawMode.follow_velocity()),
    Circle([0, 0, -1], 2.0, speed_mps=-1.5, ramp_s=1.0, duration_s=8.0,
           yaw=YawMode.spin(0.7, 0.2)),
    Figure8([0, 0, -1], 1.0, 0.5, 1.0, yaw=YawMode.follow_velocity(0.1)),
    Figure8([0.5, 0, -2], 2.0, 1.0, 0.8, ramp_s=2.0, yaw=YawMode.follow_velocity()),
    Helix([0, 0, -1], 1.0, 1.5, 0.4, ramp_s=1.5, duration_s=9.0, yaw=YawMode.spin(-0.5)),
    Line([0, 0, -1], [2, 1, -2], 3.0, yaw=YawMode.spin(0.4, 1.0)),
    Hover([1, 1, -1], YawMode.spin(1.0), ramp_s=1.0),
    TakeoffLand([0, 0, 0], 1.2, 1.0, v_max_mps=0.6, a_max_mps2=1.0, yaw_rad=0.4),
]


@pytest.mark.parametrize('tr', SHAPES, ids=lambda t: type(t).__name__)
def test_analytic_derivatives_match_finite_differences(tr):
    T = tr.check_horizon_s
    times = np.linspace(0.05, T - 0.05, 23)
    check_derivatives(tr, times)


def test_figure8_reference_case():
    tr = Figure8([0, 0, -1], a_m=1.0, b_m=0.5, omega_radps=1.0)
    assert tr.duration_s == math.inf
    for t in np.linspace(0, 7, 15):
        s = tr.sample(t)
        np.testing.assert_allclose(s.p_ned_m, [math.sin(t), 0.5 * math.sin(2 * t), -1.0],
                                   atol=1e-14)
        np.testing.assert_allclose(s.v_ned_mps, [math.cos(t), math.cos(2 * t), 0.0], atol=1e-14)
        np.testing.assert_allclose(s.s_ned_mps4, [math.sin(t), 8 * math.sin(2 * t), 0.0],
                                   atol=1e-13)
    assert tr.check_horizon_s == pytest.approx(2 * math.pi)


def test_circle_starts_on_reference_and_ramps_from_rest():
    c = np.array([1.0, -1.0, -2.0])
    tr = Circle(c, 1.5, 2.0, phase0_rad=0.7, ramp_s=1.0, duration_s=6.0)
    s0 = tr.sample(0.0)
    np.testing.assert_allclose(s0.p_ned_m, c + 1.5 * np.array([math.cos(0.7), math.sin(0.7), 0]))
    for name in NAMES[1:]:
        np.testing.assert_allclose(getattr(s0, name), 0.0, atol=1e-12)
    for t in np.linspace(0, 6, 61):
        assert np.linalg.norm(tr.sample(t).p_ned_m - c) == pytest.approx(1.5, abs=1e-12)
    # full speed between the ramps, snap-continuous at the ramp ends
    assert np.linalg.norm(tr.sample(3.0).v_ned_mps) == pytest.approx(3.0, rel=1e-12)
    for tj in (1.0, 5.0):
        a, b = tr.sample(tj - 1e-7), tr.sample(tj + 1e-7)
        for name in NAMES:
            assert np.max(np.abs(getattr(a, name) - getattr(b, name))) < 1e-4
    # ends at rest and holds
    for t in (6.0, 7.5):
        s = tr.sample(t)
        for name in NAMES[1:]:
            np.testing.assert_allclose(getattr(s, name), 0.0, atol=1e-9)
    np.testing.assert_allclose(tr.sample(7.5).p_ned_m, tr.sample(6.0).p_ned_m)


def test_circle_without_ramp_has_reference_velocity_at_start():
    tr = Circle([0, 0, -1], 2.0, 0.5)
    np.testing.assert_allclose(tr.sample(0.0).v_ned_mps, [0.0, 1.0, 0.0], atol=1e-15)
    # omega > 0: North -> East, clockwise seen from above
    assert tr.sample(0.5).p_ned_m[1] > 0


def test_helix_climbs():
    tr = Helix([0, 0, -1], 1.0, 2.0, 0.5)
    assert tr.sample(4.0).p_ned_m[2] == pytest.approx(-1.0 - 2.0, abs=1e-12)
    assert tr.sample(1.0).v_ned_mps[2] == pytest.approx(-0.5)


def test_follow_velocity_yaw_points_along_velocity():
    for tr in (Figure8([0, 0, -1], 1.0, 0.5, 1.0, yaw='follow_velocity'),
               Circle([0, 0, -1], 1.0, -0.8, yaw='follow_velocity')):
        for t in np.linspace(0.1, 6, 13):
            s = tr.sample(t)
            assert math.cos(s.yaw_rad - math.atan2(s.v_ned_mps[1], s.v_ned_mps[0])) == \
                pytest.approx(1.0, abs=1e-12)
    # with a ramp, the heading at rest is the path tangent (no jump at t = 0)
    tr = Circle([0, 0, -1], 1.0, 1.0, ramp_s=1.0, yaw='follow_velocity')
    assert math.cos(tr.sample(0.0).yaw_rad - tr.sample(0.01).yaw_rad) > 0.9999


def test_spin_and_fixed_yaw():
    tr = Circle([0, 0, -1], 1.0, 1.0, ramp_s=1.0, yaw=YawMode.spin(0.8, 0.3))
    assert tr.sample(0.0).yaw_rad == pytest.approx(0.3)
    assert tr.sample(0.0).yaw_rate_radps == 0.0
    assert tr.sample(2.0).yaw_rate_radps == pytest.approx(0.8)
    fixed = Figure8([0, 0, -1], yaw=1.0)
    assert {fixed.sample(t).yaw_rad for t in (0.0, 1.0, 2.0)} == {1.0}


def test_line_and_takeoff_land_rest_to_rest_within_limits():
    ln = Line([0, 0, -1], [3, 4, -1], v_max_mps=1.0, a_max_mps2=0.5)
    t = np.linspace(0, ln.duration_s, 2001)
    v = max(np.linalg.norm(ln.sample(x).v_ned_mps) for x in t)
    a = max(np.linalg.norm(ln.sample(x).a_ned_mps2) for x in t)
    assert v <= 1.0 + 1e-6 and a <= 0.5 + 1e-6 and (v > 0.99 or a > 0.495)
    for x in (0.0, ln.duration_s):
        s = ln.sample(x)
        for name in NAMES[1:]:
            np.testing.assert_allclose(getattr(s, name), 0.0, atol=1e-12)
    tl = TakeoffLand([1, 2, 0], height_m=1.5, hover_s=2.0)
    assert tl.sample(0.0).p_ned_m[2] == 0.0
    assert tl.sample(tl.parts[0].duration_s + 1.0).p_ned_m[2] == pytest.approx(-1.5)
    assert tl.sample(tl.duration_s).p_ned_m == pytest.approx([1, 2, 0])


def test_time_scaled_scales_derivatives():
    base = Figure8([0, 0, -1], 1.0, 0.5, 1.0, yaw='follow_velocity')
    k = 2.5
    tr = TimeScaled(base, k)
    s, b = tr.sample(3.0), base.sample(3.0 / k)
    np.testing.assert_allclose(s.p_ned_m, b.p_ned_m)
    np.testing.assert_allclose(s.a_ned_mps2, b.a_ned_mps2 / k ** 2)
    np.testing.assert_allclose(s.s_ned_mps4, b.s_ned_mps4 / k ** 4)
    assert s.yaw_acc_radps2 == pytest.approx(b.yaw_acc_radps2 / k ** 2)
    check_derivatives(tr, [0.5, 4.0, 9.0])


def test_sequence_rejects_jumps():
    with pytest.raises(ValueError, match='position jumps'):
        TrajectorySequence([Line([0, 0, 0], [1, 0, 0], 1.0), Hover([2, 0, 0])])
    with pytest.raises(ValueError, match='infinite'):
        TrajectorySequence([Hover([0, 0, 0]), Hover([0, 0, 0])])


def test_input_validation():
    with pytest.raises(ValueError, match=r'shape \(3,\)'):
        Circle([0, 0], 1.0, 1.0)
    with pytest.raises(ValueError, match='radius_m'):
        Circle([0, 0, 0], -1.0, 1.0)
    with pytest.raises(ValueError, match='exactly one'):
        Circle([0, 0, 0], 1.0)
    with pytest.raises(ValueError, match='2 \\* ramp_s'):
        Circle([0, 0, 0], 1.0, 1.0, ramp_s=2.0, duration_s=3.0)
    with pytest.raises(ValueError, match='yaw mode'):
        YawMode('wobble')
    with pytest.raises(ValueError, match='finite scalar'):
        Hover([0, 0, 0]).sample(float('inf'))
    with pytest.raises(ValueError, match='finite'):
        Hover([0, np.nan, 0])


@settings(max_examples=30)
@given(st.floats(0.2, 3.0), st.floats(0.2, 3.0), st.floats(-2.0, 2.0).filter(lambda w: abs(w) > 0.1),
       st.floats(0.0, 2.0), st.floats(-math.pi, math.pi), st.sampled_from(['fixed', 'follow_velocity']))
def test_property_figure8_derivatives(a, b, w, ramp, phase, yaw):
    tr = Figure8([0, 0, -1], a, b, w, phase0_rad=phase, ramp_s=ramp, yaw=yaw)
    check_derivatives(tr, [0.3, ramp + 0.1, ramp + 1.3], h=1e-4, rtol=2e-5)


# ---------------------------------------------------------------------------
# the kernels (quad_planner._kernels, issue 8): compiled = interpreted, packing
# ---------------------------------------------------------------------------

import dataclasses  # noqa: E402

import quad_planner.trajectories as trajectories_module  # noqa: E402
from quad_core.jit import JIT_ENABLED  # noqa: E402
from quad_core.types import TrajectorySample  # noqa: E402
from quad_planner import _kernels as K  # noqa: E402
from quad_planner.trajectories import Trajectory, follow_velocity_yaw  # noqa: E402

needs_jit = pytest.mark.skipif(not JIT_ENABLED, reason='numba off: only the interpreted kernel')


KI = load_interpreted('quad_planner._kernels')
yaw_modes = st.sampled_from([YawMode.fixed(0.4), YawMode.follow_velocity(-0.3),
                             YawMode.spin(1.3, 0.2), YawMode.spin(-0.7)])


def shapes():
    centre = st.tuples(*[st.floats(-5, 5)] * 3)
    omega = st.floats(-3.0, 3.0).filter(lambda w: abs(w) > 0.05)
    # ramps of 0 or >= 1 ms (a ramp of ~1e-308 s would underflow ramp^2 to 0)
    timing = st.tuples(st.one_of(st.just(0.0), st.floats(1e-3, 2.0)),
                       st.sampled_from([math.inf, 6.0, 11.0]))
    return st.one_of(
        st.builds(lambda c, r, w, ph, tm, y: Circle(c, r, w, phase0_rad=ph, ramp_s=tm[0],
                                                    duration_s=tm[1], yaw=y),
                  centre, st.floats(0.1, 4.0), omega, st.floats(-4, 4), timing, yaw_modes),
        st.builds(lambda c, a, b, w, tm, y: Figure8(c, a, b, w, ramp_s=tm[0], duration_s=tm[1],
                                                    yaw=y),
                  centre, st.floats(0.1, 4.0), st.floats(0.1, 4.0), omega, timing, yaw_modes),
        st.builds(lambda c, r, w, v, tm, y: Helix(c, r, w, v, ramp_s=tm[0], duration_s=tm[1],
                                                  yaw=y),
                  centre, st.floats(0.1, 4.0), omega, st.floats(-2, 2), timing, yaw_modes),
        st.builds(lambda a, b, T, y: Line(a, b, T, yaw=y), centre, centre, st.floats(0.1, 9.0),
                  yaw_modes),
        st.builds(lambda c, tm, y: Hover(c, y, ramp_s=tm[0], duration_s=tm[1]), centre, timing,
                  yaw_modes))


def kernel_of(tr):
    return {Line: 'line_sample', Hover: 'hover_sample'}.get(type(tr), 'phase_sample')


@needs_jit
@settings(max_examples=300)
@given(shapes(), st.floats(-1.0, 12.0))
def test_compiled_and_interpreted_shape_kernels_agree(tr, t):
    """Each shape kernel compiled (arrays) and as plain Python (lists): the same
    sample buffer, bit for bit."""
    name = kernel_of(tr)
    b1, b2 = np.full((6, 3), np.nan), np.full((6, 3), np.nan)
    getattr(K, name)(tr._params(), trajectories_module._SIG, t, b1)
    getattr(KI, name)(np.asarray(tr._params()).tolist(),
                      np.asarray(trajectories_module._SIG).tolist(), t, b2)
    assert np.array_equal(b1, b2)
    s = tr.sample(t)
    assert np.array_equal(np.array([s.p_ned_m, s.v_ned_mps, s.a_ned_mps2, s.j_ned_mps3,
                                    s.s_ned_mps4]), b1[:5])
    assert [s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2] == b1[5].tolist()
    assert all(type(x) is float for x in (s.t_s, s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2))


@settings(max_examples=100)
@given(st.lists(st.floats(-50, 50), min_size=15, max_size=15), st.floats(-2, 2),
       st.floats(-0.2, 0.2), st.floats(0.05, 0.5))
def test_follow_velocity_yaw_compiled_and_interpreted_agree(d, offset, scale, min_speed):
    D = np.array(d).reshape(5, 3) * scale
    got = follow_velocity_yaw(D, offset, min_speed)
    want = KI.follow_velocity_yaw(D.tolist(), offset, min_speed)
    # math.hypot (compiled: libm) may differ from CPython's in the last bit; it only
    # decides the branch, so compare away from the thresholds
    h = [math.hypot(D[k, 0], D[k, 1]) for k in range(1, 5)]
    if abs(h[0] - min_speed) > 1e-12 and all(abs(x - 1e-9) > 1e-18 for x in h):
        assert got == want
    assert all(type(x) is float for x in got)


def test_reassigned_attributes_are_packed_again():
    tr = Circle([0, 0, -1], 1.0, 1.0)
    assert tr.sample(0.0).p_ned_m[0] == 1.0
    tr.radius_m = 2.0
    assert tr.sample(0.0).p_ned_m[0] == 2.0
    tr.yaw_mode = YawMode.spin(1.0)
    assert tr.sample(1.0).yaw_rate_radps == 1.0


def test_samples_are_ordinary_frozen_dataclasses_with_own_vectors():
    for tr in SHAPES + [TimeScaled(SHAPES[2], 1.5)]:
        s = tr.sample(0.7)
        ref = TrajectorySample(*[getattr(s, f.name) for f in dataclasses.fields(s)])
        assert repr(s) == repr(ref) and vars(s).keys() == vars(ref).keys()
        with pytest.raises(dataclasses.FrozenInstanceError):
            s.t_s = 1.0
        before = s.p_ned_m.copy()
        s.v_ned_mps[:] = 123.0                      # the vectors do not overlap
        assert np.array_equal(s.p_ned_m, before) and tr.sample(0.7).v_ned_mps[0] != 123.0
    assert trajectories_module._FAST_SAMPLE


def test_time_scaled_of_a_foreign_trajectory_keeps_numpy_semantics():
    """A user trajectory whose samples hold lists / float32: TimeScaled scales them
    as numpy does (the kernel takes float64 vectors only)."""
    class Odd(Trajectory):
        duration_s = math.inf

        def sample(self, t_s):
            z = np.zeros(3, dtype=np.float32) + np.float32(t_s)
            return TrajectorySample(t_s, [0.0, 0.0, -1.0], z, z, z, z, 0.5, 1.0, 2.0)
    s = TimeScaled(Odd(), 2.0).sample(1.0)
    assert s.v_ned_mps.dtype == np.float32 and s.v_ned_mps[0] == np.float32(0.25)
    assert s.s_ned_mps4[0] == np.float32(0.5) / np.float32(16.0)
    assert (s.yaw_rad, s.yaw_rate_radps, s.yaw_acc_radps2) == (0.5, 0.5, 0.5)
