"""The planner's pure planning (quad_planner.planning, no ROS): settings in both input
frames, plans from moving states, the plan schedule's switches, grid and stamps (unit
and seeded property tests)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from helpers_setpoint import assert_setpoint_equal as _assert_setpoint_equal
from helpers_setpoint import planner_values as _values
from helpers_setpoint import same_setpoint as _same_setpoint
from quad_core.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned
from quad_core.vehicle import load_vehicle
from quad_planner import planning as pl
from quad_planner.flatness import flat_to_setpoint
from quad_planner.minsnap import MinSnapTrajectory
from quad_planner.trajectories import Circle

DT_NS = 2_000_000
VEHICLE = load_vehicle('crazyflie')


def test_enu_input_frame_gives_the_same_plan_as_ned():
    wp_ned = np.array([[1.0, 0.0, -1.0], [2.0, 3.0, -2.0], [0.0, 1.0, -1.5]])
    yaws_ned = [0.1, 1.2, -2.0]
    wp_enu = np.array([ned_to_enu(p) for p in wp_ned])
    yaws_enu = [yaw_enu_to_ned(y) for y in yaws_ned]          # the map is its own inverse
    a = pl.settings_from_values(_values('ned', trajectory='waypoints',
                                        waypoints_m=list(wp_ned.ravel()),
                                        waypoint_yaws_rad=yaws_ned))
    b = pl.settings_from_values(_values('enu', trajectory='waypoints',
                                        waypoints_m=list(wp_enu.ravel()),
                                        waypoint_yaws_rad=yaws_enu))
    np.testing.assert_allclose(a.waypoints_ned_m, b.waypoints_ned_m, atol=1e-15)
    np.testing.assert_allclose(a.waypoint_yaws_ned_rad, b.waypoint_yaws_ned_rad, atol=1e-12)
    # frame-dependent defaults mean the same place (1 m up, fence below ground at 0.5 m)
    np.testing.assert_allclose(a.center_ned_m, b.center_ned_m)
    np.testing.assert_allclose(a.geofence_min_ned_m, b.geofence_min_ned_m)
    np.testing.assert_allclose(a.geofence_max_ned_m, b.geofence_max_ned_m)
    np.testing.assert_allclose(enu_to_ned(pl.ned_default('center_m', 'enu')), [0.0, 0.0, -1.0])
    # the waypoints plan from the first waypoint passes through all of them, with their yaws
    start = pl.rest_sample(wp_ned[0], yaws_ned[0])
    tr = pl.check_plan(pl.build_plan(a, start), a, VEHICLE)
    assert isinstance(tr, MinSnapTrajectory)
    for t, p, y in zip(tr.breakpoints_s, wp_ned, yaws_ned):
        s = tr.sample(float(t))
        np.testing.assert_allclose(s.p_ned_m, p, atol=1e-9)
        assert math.cos(s.yaw_rad - y) == pytest.approx(1.0, abs=1e-9)
    # ENU yaw rate has the opposite sign
    c = pl.settings_from_values(_values('enu', yaw_mode='spin', yaw_rate_radps=0.5))
    assert c.yaw_rate_ned_radps == -0.5


def test_waypoints_fly_explicit_segment_times_exactly():
    """Issue 18: segment_times_s, one per waypoint (the first from the start), is flown as
    given: the plan reaches waypoint k at the sum of the first k durations, with no
    stretching (the allocated plan of the same waypoints has other times); a first
    waypoint at the start drops its duration with it. Bad lists are refused by name."""
    wp = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 1.5, -1.5], [0.0, 1.0, -1.0]])
    times = [0.7, 2.5, 1.8, 3.1]
    s = pl.settings_from_values(_values(trajectory='waypoints', waypoints_m=list(wp.ravel()),
                                        segment_times_s=times))
    start = pl.rest_sample([0.0, 0.0, -1.0], 0.0)           # = the first waypoint
    tr = pl.check_plan(pl.build_plan(s, start), s, VEHICLE)
    assert isinstance(tr, MinSnapTrajectory)
    np.testing.assert_array_equal(tr.segment_times_s, times[1:])
    for t, p in zip(np.cumsum([0.0] + times[1:]), wp):
        np.testing.assert_allclose(tr.sample(float(t)).p_ned_m, p, atol=1e-9)
    assert tr.duration_s == pytest.approx(sum(times[1:]), abs=1e-12)
    away = pl.rest_sample([-1.0, 0.0, -1.0], 0.0)           # not at a waypoint: all four
    tr2 = pl.build_plan(s, away)
    np.testing.assert_array_equal(tr2.segment_times_s, times)
    auto = pl.settings_from_values(_values(trajectory='waypoints', waypoints_m=list(wp.ravel())))
    assert not np.allclose(pl.build_plan(auto, start).segment_times_s, times[1:])
    for bad in ([1.0, 2.0], [1.0, 2.0, 0.0, 1.0], [1.0, float('nan'), 1.0, 1.0],
                [1.0, -2.0, 1.0, 1.0]):
        with pytest.raises(ValueError, match='segment_times_s'):
            pl.settings_from_values(_values(trajectory='waypoints',
                                            waypoints_m=list(wp.ravel()), segment_times_s=bad))


def test_approach_from_a_moving_state_is_continuous_and_reaches_the_shape():
    s = pl.settings_from_values(_values(trajectory='circle', center_m=[3.0, -2.0, -2.0]))
    circle = Circle(s.center_ned_m, s.radius_m, speed_mps=s.speed_mps, ramp_s=s.ramp_s)
    # a reference state in motion (as at a replan): position, velocity, acceleration, jerk
    moving = Circle([0.0, 0.0, -1.0], 1.0, speed_mps=1.0, ramp_s=2.0).sample(1.0)
    tr = pl.check_plan(pl.build_plan(s, moving), s, VEHICLE)
    s0 = tr.sample(0.0)
    for name in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3'):
        np.testing.assert_allclose(getattr(s0, name), getattr(moving, name), atol=1e-9,
                                   err_msg=name)
    assert math.cos(s0.yaw_rad - moving.yaw_rad) == pytest.approx(1.0, abs=1e-12)
    T = tr.starts_s[1]                    # approach done: on the circle from its start
    for dt in (0.0, 0.5, 3.0):
        np.testing.assert_allclose(tr.sample(T + dt).p_ned_m, circle.sample(dt).p_ned_m,
                                   atol=1e-9)
    # the limits hold along the approach (feasibility used v_max, a_max)
    ts = np.linspace(0.0, T, 400)
    assert max(np.linalg.norm(tr.sample(t).v_ned_mps) for t in ts) <= s.v_max_mps * 1.01
    # far away and too fast: refused naming the limit
    bad = pl.settings_from_values(_values(trajectory='circle', radius_m=0.3, speed_mps=5.0))
    with pytest.raises(pl.PlanError, match='limit'):
        pl.check_plan(pl.build_plan(bad, moving), bad, VEHICLE)
    slow = pl.settings_from_values(_values(trajectory='line', slow_down_if_infeasible=True,
                                           v_max_mps=0.5, line_end_m=[6.0, 0.0, -1.0]))
    tr = pl.check_plan(pl.build_plan(slow, pl.rest_sample([0.0, 0.0, -1.0])), slow, VEHICLE)
    assert tr.sample(tr.duration_s).p_ned_m == pytest.approx([6.0, 0.0, -1.0])


def test_plan_schedule_switch_grid_and_stamps():
    """PlanSchedule: plan i in force on (o_i, o_(i+1)] (the old plan's setpoint at the
    switch), each plan's own grid after its origin (here the spacing changes), header
    stamps with offsets >= 0, forgetting what no later horizon needs. Oracle: the
    flatness map of each trajectory at its own time."""
    from quad_planner.trajectories import Hover
    a_tr = Circle([0.0, 0.0, -1.0], 1.0, speed_mps=0.5, ramp_s=1.0)
    o_a = 1_000_000
    sch = pl.PlanSchedule(pl.Plan(a_tr, o_a, VEHICLE, dt_ns=DT_NS))
    t1, s1 = sch.horizon(o_a, 11)
    assert t1 == [o_a + i * DT_NS for i in range(11)] and sch.stamp_ns(o_a) == o_a
    T = t1[-1]                                   # switch at the end of what was sent
    b_tr = Hover([1.0, 2.0, -1.5], 0.3)
    dt_b = 5_000_000
    with pytest.raises(ValueError, match='after'):
        sch.append(pl.Plan(b_tr, o_a, VEHICLE, dt_ns=dt_b))
    sch.append(pl.Plan(b_tr, T, VEHICLE, dt_ns=dt_b))
    t_start = sch.grid_floor(T - 3 * DT_NS - 1)
    assert t_start == T - 4 * DT_NS
    t2, s2 = sch.horizon(t_start, 8)
    assert t2 == [T - 4 * DT_NS, T - 3 * DT_NS, T - 2 * DT_NS, T - DT_NS, T,
                  T + dt_b, T + 2 * dt_b, T + 3 * dt_b]
    assert sch.stamp_ns(t_start) == o_a and sch.stamp_ns(T) == T
    first = dict(zip(t1, s1))
    for t, sp in zip(t2[:5], s2[:5]):            # up to and at the switch: the old plan
        assert _same_setpoint(sp, first[t])
        _assert_setpoint_equal(sp, flat_to_setpoint(a_tr.sample((t - o_a) / 1e9), VEHICLE))
    for t, sp in zip(t2[5:], s2[5:]):
        _assert_setpoint_equal(sp, flat_to_setpoint(b_tr.sample((t - T) / 1e9), VEHICLE))
    assert sch.sample(T).p_ned_m == pytest.approx(a_tr.sample((T - o_a) / 1e9).p_ned_m)
    assert sch.grid_floor(T + 7_000_000) == T + dt_b
    # forgetting: a horizon at the switch still needs the old plan; after it, not
    sch.forget_before(T)
    assert len(sch.plans) == 2
    t3, s3 = sch.horizon(T, 3)
    assert _same_setpoint(s3[0], first[T])
    sch.forget_before(T + dt_b)
    assert len(sch.plans) == 1 and sch.latest.trajectory is b_tr
    # recomputed after the cache was dropped (one batch): still bit-identical
    sch.forget_before(T + 100 * dt_b)
    assert not sch.latest._cache
    t4, s4 = sch.horizon(T + dt_b, 3)
    assert all(_same_setpoint(x, y) for x, y in zip(s4, s2[5:8]))


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=15)      # ~0.15 s each (flatness map per new grid time)
@given(st.lists(st.tuples(st.sampled_from([1_000_000, 2_000_000, 5_000_000]),
                          st.integers(3, 12), st.floats(0.0, 1.0)), min_size=1, max_size=4),
       st.integers(0, 2**31))
def test_plan_schedule_property_horizons_agree_and_stay_on_grid(switches, seed):
    """Plans appended at the end of the furthest horizon sent (as the node does), with
    their own spacing; horizons from random grid times in between: times increase on
    the grid of the plan started there, offsets from the stamp are >= 0, every time
    has one setpoint in all horizons (bit-identical), the in-force plan's."""
    rng = np.random.default_rng(seed)
    trs = [Circle([float(i), 0.0, -1.0], 0.5 + 0.1 * i, speed_mps=0.3, ramp_s=1.0)
           for i in range(len(switches) + 1)]
    sch = pl.PlanSchedule(pl.Plan(trs[0], 0, VEHICLE, dt_ns=DT_NS))
    sent: dict = {}
    origins = [0]
    end = 0

    def publish(t_start, n):
        nonlocal end
        times, sps = sch.horizon(t_start, n)
        stamp = sch.stamp_ns(t_start)
        assert all(b > a for a, b in zip(times, times[1:])) and times[0] - stamp >= 0
        for t, sp in zip(times, sps):
            p = sch._started(t)
            assert (t - p.origin_ns) % p.dt_ns == 0
            if t in sent:
                assert _same_setpoint(sent[t], sp)
            sent[t] = sp
        end = max(end, times[-1])
        return times

    publish(0, 6)
    for i, (dt, n, u) in enumerate(switches):
        lo = sch.grid_floor(origins[-1])
        t = sch.grid_floor(lo + int(u * (end - lo)))       # a later odometry time
        publish(t, n)
        origins.append(end)
        sch.append(pl.Plan(trs[i + 1], end, VEHICLE, dt_ns=dt))
        publish(end, n)
        publish(sch.grid_floor(int(rng.integers(t, end + 1))), n)
    for t, sp in sent.items():
        i = max([0] + [k for k, o in enumerate(origins) if o < t])
        _assert_setpoint_equal(sp, flat_to_setpoint(trs[i].sample((t - origins[i]) / 1e9),
                                                    VEHICLE))
