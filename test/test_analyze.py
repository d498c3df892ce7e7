"""quad_record.analyze / reader / plots: flight analysis of recordings.

Recordings are synthetic flights (quad_record.synthetic, written with quad_record.bag) with
known injected errors; the expected statistics are recomputed here independently with numpy
and scipy.spatial.transform.Rotation (attitude / yaw errors), not with quad_core.frames.
Error-file cases run the CLI as a subprocess: one line on stderr, non-zero exit, no traceback.
"""
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from quad_record.decode import FastDecoder, MessageDecoder, RefPoint, choose_namespace
from quad_record.metrics import AnalysisOptions, analyze_recording
from quad_record.monitors import GroundMonitor, IntervalStats, SetpointTimeline
from quad_record.bag import BagWriter, BagWriterOptions, CompressionType, TopicInfo
from quad_record.reader import Recording, RecordingError, import_message_type
from quad_record.synthetic import SyntheticFlight, write_synthetic_flight

PY = sys.executable


def run_cli(*args, env=None, **kw):
    return subprocess.run([PY, '-m', 'quad_record.analyze', *map(str, args)], capture_output=True,
                          text=True, timeout=120, env=env or dict(os.environ), **kw)


def assert_one_line_error(r, code=None, contains=''):
    assert r.returncode != 0, r
    if code is not None:
        assert r.returncode == code, (r.returncode, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1, r.stderr
    assert 'Traceback' not in r.stderr and 'Traceback' not in r.stdout
    assert contains.lower() in lines[0].lower(), lines[0]


def q_scipy(q_wxyz):
    q = np.asarray(q_wxyz)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])


def expected_errors(tr, sel=slice(None)):
    """Independent oracle: errors of odometry against the reference rows of `tr`."""
    e_p = tr.p_odom[sel] - tr.p_ref[sel]
    e_v = tr.v_odom_ned[sel] - tr.v_ref[sel]
    R, Rd = q_scipy(tr.q_odom[sel]), q_scipy(tr.q_des[sel])
    e_att = (Rd.inv() * R).magnitude()
    yaw = R.as_euler('ZYX')[:, 0]
    yaw_d = Rd.as_euler('ZYX')[:, 0]
    e_yaw = (yaw - yaw_d + np.pi) % (2 * np.pi) - np.pi
    return e_p, e_v, e_att, e_yaw


def rms(a, axis=0):
    return np.sqrt(np.mean(np.asarray(a) ** 2, axis=axis))


# ---------------------------------------------------------------------------
# recordings (module scope: written once)
# ---------------------------------------------------------------------------

CFG = SyntheticFlight(duration_s=2.0, rate_hz=500.0, drop_odom=(400, 10), rtf=2.0)


@pytest.fixture(scope='module')
def rec_dir():
    d = Path(tempfile.mkdtemp(prefix='qa_analyze_'))
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope='module')
def flight(rec_dir):
    # small chunks so that a cut file still holds complete chunks
    opts = BagWriterOptions(chunk_size_bytes=32 * 1024)
    path = rec_dir / 'flight.mcap'
    truth = write_synthetic_flight(path, CFG, options=opts)
    return path, truth


@pytest.fixture(scope='module')
def worse_flight(rec_dir):
    cfg = SyntheticFlight(duration_s=1.0, pos_err_amp_m=(0.05, 0.05, 0.05), yaw_err_amp_rad=0.2)
    path = rec_dir / 'worse.mcap'
    return path, write_synthetic_flight(path, cfg)


# ---------------------------------------------------------------------------
# metrics against independent values
# ---------------------------------------------------------------------------

def test_tracking_errors_match_independent_oracle(flight):
    path, tr = flight
    r = analyze_recording(path)
    assert r.complete and r.problems == []
    t = r.tracking
    n = len(tr.t_ns)
    assert t.matched == {'exact': n, 'interp': 0, 'nearest': 0, 'unmatched': 0}
    e_p, e_v, e_att, e_yaw = expected_errors(tr)
    pe, ve = t.position_error_m, t.velocity_error_mps
    np.testing.assert_allclose(pe.rms, rms(e_p), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pe.max_abs, np.abs(e_p).max(axis=0), rtol=1e-9)
    np.testing.assert_allclose(pe.mean, e_p.mean(axis=0), rtol=1e-7, atol=1e-12)
    assert pe.rms_norm == pytest.approx(np.sqrt(np.mean(np.sum(e_p ** 2, axis=1))), rel=1e-9)
    assert pe.max_norm == pytest.approx(np.linalg.norm(e_p, axis=1).max(), rel=1e-9)
    np.testing.assert_allclose(ve.rms, rms(e_v), rtol=1e-9, atol=1e-12)
    assert t.attitude_error_rad.rms == pytest.approx(rms(e_att), rel=1e-7)
    assert t.attitude_error_rad.max_abs == pytest.approx(e_att.max(), rel=1e-7)
    assert t.yaw_error_rad.rms == pytest.approx(rms(e_yaw), rel=1e-7)
    assert t.yaw_error_rad.max_abs == pytest.approx(np.abs(e_yaw).max(), rel=1e-7)
    # the injected amplitudes bound the errors (sanity of the oracle itself)
    assert np.all(np.abs(e_p).max(axis=0) <= np.array(CFG.pos_err_amp_m) + 1e-12)
    assert rms(e_att) > 0.5 * CFG.roll_err_amp_rad / np.sqrt(2)


def test_interpolated_setpoints(rec_dir):
    """Setpoints at 1/5 of the odometry rate: odometry between two setpoints is compared
    with the linear interpolation of the reference (independently: np.interp)."""
    cfg = SyntheticFlight(duration_s=1.0, setpoint_every=5, pos_err_amp_m=(0.0, 0.0, 0.0))
    path = rec_dir / 'interp.mcap'
    tr = write_synthetic_flight(path, cfg)
    r = analyze_recording(path, AnalysisOptions(match_tolerance_s=0.01))
    n = len(tr.t_ns)
    sp_idx = np.arange(0, n, 5)
    m = r.tracking.matched
    # points after the last setpoint have no right neighbour: nearest within the tolerance
    assert m['exact'] == len(sp_idx)
    assert m['interp'] == sp_idx[-1] - len(sp_idx) + 1
    assert m['nearest'] == n - 1 - sp_idx[-1]
    assert m['unmatched'] == 0
    t = tr.t_ns.astype(float)
    ref_i = np.stack([np.interp(t[:sp_idx[-1] + 1], t[sp_idx], tr.p_ref[sp_idx, k]) for k in range(3)], axis=1)
    tail = np.repeat(tr.p_ref[sp_idx[-1]][None], n - 1 - sp_idx[-1], axis=0)
    e_p = tr.p_odom - np.concatenate([ref_i, tail])
    np.testing.assert_allclose(r.tracking.position_error_m.rms, rms(e_p), rtol=1e-6, atol=1e-12)
    # interpolation error of a circle chord is > 0: the comparison above is not trivial
    assert r.tracking.position_error_m.rms_norm > 1e-6


@pytest.mark.parametrize('drop', [(0, 0), (300, 1), (300, 2)],
                         ids=['complete', 'one_dropped', 'two_dropped'])
def test_stamped_streams_are_timed_on_their_stamps(tmp_path, drop):
    """Issue 17: a recorder logs with the latest /clock at arrival, so log times of a
    perfectly regular stream jitter by a tick (here every second message of each topic is
    logged 1 ms late). Stamped topics are timed on their stamps: 0 gaps, the exact period
    and rate; one or two really dropped states are one gap on each stamped topic. The
    setpoint's header stamp is its plan origin, so it stays on log time."""
    path = tmp_path / 'jitter.mcap'
    cfg = SyntheticFlight(duration_s=1.0, rate_hz=500.0, log_jitter_ns=1_000_000, drop_odom=drop)
    write_synthetic_flight(path, cfg)
    r = analyze_recording(path)
    for name in ('/clock', '/quad1/odom_ned', '/quad1/motor_speeds'):
        t = r.topics[name]
        assert (t.time_base, t.nominal_period_s, t.duplicates) == ('stamp', 0.002, 0), name
        assert t.gaps == (1 if drop[1] else 0), name
        assert t.rate_hz == pytest.approx((t.count - 1) / (t.last_s - t.first_s), rel=1e-9)
        if not drop[1]:
            assert t.rate_hz == pytest.approx(500.0, rel=1e-9)
        assert t.max_gap_s == pytest.approx(0.002 * (drop[1] + 1), rel=1e-12)
    assert r.topics['/quad1/setpoint'].time_base == 'log'
    # the control: the log times really jitter (1 and 3 ms intervals, not 2)
    from quad_record.reader import Recording
    log = [m.log_time_ns for m in Recording(path).messages({'/quad1/motor_speeds'})]
    assert {1_000_000, 3_000_000} <= set(np.diff(log).tolist())


def test_duplicate_and_out_of_order_stamps_are_counted(tmp_path):
    """A message repeating the newest stamp is a duplicate, an older one out of order;
    neither makes an interval (so no false gap, no zero period)."""
    from quad_record.bag import BagWriter, TopicInfo
    from quad_ros import conversions as conv
    from rclpy.serialization import serialize_message
    path = tmp_path / 'dups.mcap'
    stamps = [0, 2, 4, 4, 6, 5, 8]          # ms
    with BagWriter(path) as bag:
        bag.add_topic(TopicInfo('/clock', 'rosgraph_msgs/msg/Clock'))
        for i, ms in enumerate(stamps):
            bag.write('/clock', serialize_message(conv.clock_message(ms * 1_000_000)), i * 1000)
    t = analyze_recording(path).topics['/clock']
    assert (t.count, t.duplicates, t.out_of_order, t.gaps) == (7, 1, 1, 0)
    assert (t.nominal_period_s, t.first_s, t.last_s) == (0.002, 0.0, 0.008)


def test_gaps_are_counted_on_periodic_topics_only():
    """A gap (an interval > 2x the nominal period) means a lost message only on a periodic
    stream: one dropped sample of a 500 Hz stream is one gap; an irregular stream (log lines,
    parameter events) has none defined (None, shown as '-'), however long its pauses."""
    from quad_record.monitors import IntervalStats
    regular = IntervalStats()
    for k in range(1000):
        regular.add(4_000_000 if k == 500 else 2_000_000)     # one sample lost at k = 500
    assert regular.regular() and regular.finish() == (0.002, 1)
    rng = np.random.default_rng(3)
    irregular = IntervalStats()
    for dt in rng.exponential(0.3, 200):                       # Poisson-like log lines
        irregular.add(int(dt * 1e9) + 1)
    assert not irregular.regular() and irregular.finish()[1] is None
    jitter = IntervalStats()                                   # +-5 % jitter: still periodic
    for dt in 0.01 * (1 + 0.05 * rng.uniform(-1, 1, 500)):
        jitter.add(int(dt * 1e9))
    assert jitter.regular() and jitter.finish()[1] == 0


def test_topic_rates_gaps_and_rtf(flight):
    path, tr = flight
    r = analyze_recording(path)
    period = 1.0 / CFG.rate_hz
    n = len(tr.t_ns)
    for name in ('/clock', '/quad1/odom_ned', '/quad1/setpoint', '/quad1/motor_speeds'):
        t = r.topics[name]
        assert t.count == n == tr.counts[name]
        span = (tr.t_ns[-1] - tr.t_ns[0]) * 1e-9
        assert t.rate_hz == pytest.approx((n - 1) / span, rel=1e-9)
        assert t.nominal_period_s == pytest.approx(period, rel=1e-6)
        assert t.max_gap_s == pytest.approx(np.diff(tr.t_ns).max() * 1e-9, rel=1e-9)
        assert t.max_gap_s == pytest.approx((CFG.drop_odom[1] + 1) * period, rel=1e-6)
        assert t.gaps == int(np.sum(np.diff(tr.t_ns) * 1e-9 > 1.5 * period)) == 1
    assert r.topics['/quad1/planned_path'].count == 1
    assert r.timing.real_time_factor == pytest.approx(CFG.rtf, rel=1e-6)
    assert r.timing.sim_span_s == pytest.approx(tr.sim_span_s, rel=1e-9)
    assert r.timing.wall_source == 'publish_time'
    # what the recording misses (issue 16): its start (the synthetic flight's first state
    # is at t0_s, a flight starts at 0) and the dropped states, said first
    tm = r.timing
    assert tm.first_state_s == pytest.approx(tr.t_ns[0] * 1e-9) and tm.first_state_s > 0
    assert tm.state_period_s == pytest.approx(period, rel=1e-9)
    assert tm.states_missing == CFG.drop_odom[1]
    assert r.warnings[0] == (f'the recording starts at t = {tm.first_state_s:.3f} s (sim time): '
                             f'the first {tm.first_state_s:.3f} s of the flight are not in it '
                             '(a recorder started after the simulator had stepped?)')
    assert r.warnings[1].startswith(f'{CFG.drop_odom[1]} state(s) missing between t = ')


def test_a_recording_from_t0_with_every_state_says_nothing_is_missing(rec_dir):
    path = rec_dir / 'from0.mcap'
    tr = write_synthetic_flight(path, SyntheticFlight(duration_s=0.5, t0_s=0.0))
    r = analyze_recording(path)
    assert r.timing.first_state_s == 0.0 and r.timing.states_missing == 0
    assert r.timing.last_state_s == pytest.approx(tr.t_ns[-1] * 1e-9)
    assert not [w for w in r.warnings if 'missing' in w or 'starts at' in w], r.warnings


def test_rtf_without_clock_topic(flight, rec_dir):
    """A recording without /clock (ros2 bag record of the vehicle topics only): the sim
    span comes from the odometry stamps, the wall span from the publish times."""
    from quad_record.reader import Recording
    path, tr = flight
    out = rec_dir / 'noclock.mcap'
    rec = Recording(path)
    chans = rec.scan_channels()
    with BagWriter(out) as bag:
        for name, ch in chans.items():
            if name != '/clock':
                bag.add_topic(TopicInfo(name, ch.schema_name))
        for m in rec.messages():
            if m.channel.topic != '/clock':
                bag.write(m.channel.topic, m.data, m.log_time_ns, m.publish_time_ns)
    r = analyze_recording(out)
    assert '/clock' not in r.topics
    assert r.timing.sim_source == 'odom_ned stamps'
    assert r.timing.sim_span_s == pytest.approx(tr.sim_span_s, rel=1e-9)
    assert r.timing.real_time_factor == pytest.approx(CFG.rtf, rel=1e-6)


def test_motor_saturation(flight):
    path, tr = flight
    r = analyze_recording(path)
    mo = r.motors
    assert mo.n == len(tr.t_ns)
    w_max = 2500.0  # crazyflie.yaml rotor_speed_max
    band = 0.005 * w_max
    np.testing.assert_allclose(mo.frac_at_max, np.mean(tr.motors >= w_max - band, axis=0))
    assert mo.frac_at_max[0] > 0.05 and mo.frac_at_max[1] == 0.0
    assert mo.frac_any_saturated == pytest.approx(np.mean(np.any(tr.motors >= w_max - band, axis=1)))
    np.testing.assert_allclose(mo.observed_max_radps, tr.motors.max(axis=0))
    # a lower --rotor-max makes more commands saturate; an option overrides the vehicle
    r2 = analyze_recording(path, AnalysisOptions(rotor_max_radps=1850.0))
    assert r2.motors.limits_source == 'option'
    lo = 1850.0 - 0.005 * 1850.0
    np.testing.assert_allclose(r2.motors.frac_at_max, np.mean(tr.motors >= lo, axis=0))
    assert any('above the max' in w for w in r2.warnings)


def test_motor_limits_inferred(flight):
    path, tr = flight
    r = analyze_recording(path, AnalysisOptions(vehicle='infer'))
    assert r.motors.limits_source == 'inferred'
    assert r.motors.rotor_speed_max_radps == pytest.approx(tr.motors.max())
    assert r.motors.rotor_speed_min_radps == pytest.approx(tr.motors.min())
    # fractions at the observed extremes, within the band (histogram: 0.5 rad/s bins)
    w_max, w_min = tr.motors.max(), tr.motors.min()
    band = 0.005 * (w_max - w_min)
    np.testing.assert_allclose(r.motors.frac_at_max, np.mean(tr.motors >= w_max - band, axis=0), atol=0.01)
    np.testing.assert_allclose(r.motors.frac_at_min, np.mean(tr.motors <= w_min + band, axis=0), atol=0.01)
    assert r.motors.frac_at_max[0] > 0.05


def _odom_row(t, z, vz=0.0, tilt=0.0):
    q = Rotation.from_euler('x', tilt).as_quat()  # x, y, z, w
    # v_frd such that v_ned.z = vz
    v_frd = Rotation.from_euler('x', tilt).inv().apply([0.0, 0.0, vz])
    return (t, 0.0, 0.0, z, q[3], q[0], q[1], q[2], *v_frd, 0.0, 0.0, 0.0)


def test_ground_contacts_and_crashes():
    g = GroundMonitor(contact_height_m=0.01, crash_speed_mps=1.0, crash_tilt_rad=np.radians(60))
    t = 0
    dt = 10_000_000
    seq = ([(0.0, 0.0, 0.0)] * 5 + [(-0.5, -1.0, 0.0)] * 5        # on ground, take off
           + [(-0.2, 0.4, 0.0), (0.0, 0.4, 0.0)] + [(0.0, 0.0, 0.0)] * 3   # gentle landing
           + [(-1.0, 0.0, 0.0)] * 3 + [(-0.1, 3.0, 0.0), (0.0, 3.0, 0.0)]  # hard landing: crash
           + [(-1.0, 0.0, 0.0)] * 2 + [(0.0, 0.2, 1.3)] + [(-2.0, 0.0, 0.0)])  # tip over: crash
    rows = []
    for z, vz, tilt in seq:
        rows.append(_odom_row(t, z, vz, tilt))
        t += dt
    # in two batches: state carries over between batches
    g.add_rows(np.array(rows[:7], float), [r[0] for r in rows[:7]])
    g.add_rows(np.array(rows[7:], float), [r[0] for r in rows[7:]])
    g.finish()
    assert g.started_on_ground is True
    assert g.n_touchdowns == 3
    assert g.n_crashes == 2
    ev = [e for e in g.events if not e['initial']]
    assert [e['crash'] for e in ev] == [False, True, True]
    assert ev[0]['impact_speed_mps'] == pytest.approx(0.4)
    assert ev[1]['impact_speed_mps'] == pytest.approx(3.0)
    assert ev[2]['max_tilt_rad'] == pytest.approx(1.3)


def test_ground_end_to_end(rec_dir):
    """An odometry-only recording of a drop at 2 m/s onto the ground: one touchdown, a
    crash. A few messages in the wrong frame (ENU 'map') are rejected and reported."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    path = rec_dir / 'drop.mcap'
    with BagWriter(path) as bag:
        bag.add_topic(TopicInfo('/odom_ned', 'nav_msgs/msg/Odometry'))
        for i in range(100):
            z = min(0.0, -1.0 + 2.0 * i * 0.01)
            od = Odometry()
            od.header.stamp.sec, od.header.stamp.nanosec = 1, i * 10_000_000
            od.header.frame_id, od.child_frame_id = 'map_ned', 'base_link_frd'
            if i in (3, 4):
                od.header.frame_id = 'map'
            od.pose.pose.position.z = z
            od.pose.pose.orientation.w = 1.0
            od.twist.twist.linear.z = 2.0 if z < 0 else 0.0
            bag.write('/odom_ned', serialize_message(od), 1_000_000_000 + i * 10_000_000)
    r = analyze_recording(path)
    assert r.namespace == ''
    assert r.ground.touchdowns == 1 and r.ground.crashes == 1
    assert r.ground.events[0]['impact_speed_mps'] == pytest.approx(2.0)
    assert r.tracking is None and r.motors is None
    assert not r.complete and r.problems == [
        "/odom_ned: 2 message(s) could not be decoded (first: MessageRejected: "
        "header.frame_id must be 'map_ned', got 'map')"]


# ---------------------------------------------------------------------------
# pure pieces
# ---------------------------------------------------------------------------

def _pt(t_ns, x):
    return RefPoint(t_ns, (x, 0.0, 0.0) + (0.0,) * 6 + (1.0, 0.0, 0.0, 0.0, 0.0)
                    + (0.1 * x, 0.0, 0.0, 0.3 + x))      # omega_frd_des, thrust_des_n


def test_timeline_newer_horizon_replaces_older_tail():
    tl = SetpointTimeline(tolerance_ns=5)
    tl.add(0, [_pt(0, 0.0), _pt(10, 1.0), _pt(20, 2.0), _pt(30, 3.0)])
    tl.add(15, [_pt(15, 10.0), _pt(25, 20.0)])         # new plan from t = 15 on
    assert tl.times == [0, 10, 15, 25]
    assert tl.lookup(20)[1] == 'interp' and tl.lookup(20)[0].row[0] == pytest.approx(15.0)
    # the feed-forward rates and thrust are interpolated too (_pt: 0.1 x, 0.3 + x)
    assert tl.lookup(20)[0].row[14] == pytest.approx(1.5)
    assert tl.lookup(20)[0].row[17] == pytest.approx(15.3)
    assert tl.lookup(10)[0].row[0] == 1.0 and tl.lookup(10)[1] == 'exact'
    tl.add(5, [_pt(5, -1.0), _pt(25, 99.0)])           # late older message: only fills gaps
    assert tl.times == [0, 5, 10, 15, 25] and tl.lookup(25)[0].row[0] == 20.0
    assert tl.lookup(40)[1] == 'unmatched'              # 15 beyond the last point, tol 5
    assert tl.lookup(28)[1] == 'nearest'
    assert tl.lookup(27, 'hold')[0].row[0] == 20.0


def test_interval_stats_median_and_gaps():
    s = IntervalStats()
    dts = [2_000_000] * 5000 + [0] * 300 + [4_500_000, 9_000_000, 3_900_000, 2_900_000]
    for d in dts:
        s.add(d)
    med, gaps = s.finish()
    assert med == pytest.approx(0.002, rel=1e-9)   # zero intervals do not define the period
    assert gaps == 3                   # 4.5, 9 and 3.9 ms > 1.5 T = 3 ms; 2.9 ms is not
    assert s.max_gap_ns == 9_000_000


def test_interval_stats_exact_period_and_gaps_from_one_lost_message():
    """A regular 2 ms topic has its exact period (the float sum once gave
    0.0019999999999999766 s); a gap is an interval > 1.5 T: one lost message (exactly 2T)
    is one, an interval of exactly 1.5 T or a jitter of 1.4 T is none."""
    s = IntervalStats()
    for d in [2_000_000] * 9000 + [4_000_000] * 300 + [3_000_000] * 5 + [2_800_000] * 5 + [3_000_001]:
        s.add(d)
    med, gaps = s.finish()
    assert s.median_ns() == 2_000_000 and med == 2_000_000 * 1e-9
    assert gaps == 301


def test_choose_namespace():
    assert choose_namespace(['/clock', '/a/odom_ned', '/a/setpoint'], None) == '/a'
    with pytest.raises(RecordingError, match='several vehicle namespaces'):
        choose_namespace(['/a/odom_ned', '/b/odom_ned'], None)
    assert choose_namespace(['/a/odom_ned', '/b/odom_ned'], 'b') == '/b'
    with pytest.raises(RecordingError, match='no stack topic'):
        choose_namespace(['/a/odom_ned'], '/c')


def test_safe_type_import():
    assert import_message_type('nav_msgs/msg/Odometry').__name__ == 'Odometry'
    for bad in ('os/msg/Path', "__import__('os')", 'nav_msgs/msg/Odometry; x', 'nav_msgs/Odometry',
                'nav_msgs/srv/Odometry', 'Nav/msg/Odometry', 'nav_msgs/msg/NoSuchType', ''):
        with pytest.raises(RecordingError):
            import_message_type(bad)


# ---------------------------------------------------------------------------
# CLI: output formats
# ---------------------------------------------------------------------------

def test_cli_text_and_json(flight):
    path, tr = flight
    r = run_cli(path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ''
    assert 'position error [m]' in r.stdout and '/quad1/odom_ned' in r.stdout
    j = run_cli(path, '--json')
    assert j.returncode == 0, j.stderr
    d = json.loads(j.stdout)
    assert d['schema'] == 'quad_flight.analysis/2'
    assert set(d) >= {'recording', 'namespace', 'complete', 'problems', 'warnings', 'messages',
                      'bytes', 'vehicle', 'topics', 'tracking', 'motors', 'ground', 'timing'}
    assert d['complete'] is True and d['namespace'] == '/quad1'
    assert d['messages'] == sum(tr.counts.values())
    pe = d['tracking']['position_error_m']
    assert set(pe) == {'n', 'rms', 'max_abs', 'mean', 'rms_norm', 'max_norm', 't_max_norm_s'}
    assert len(pe['rms']) == 3 and all(isinstance(x, float) for x in pe['rms'])
    assert set(d['timing']) == {'sim_source', 'sim_span_s', 'wall_span_s', 'wall_source',
                                'real_time_factor', 'first_state_s', 'last_state_s',
                                'state_period_s', 'states_missing'}
    assert d['warnings'][0].startswith('the recording starts at t = ')
    assert r.stdout.index('the recording starts at t = ') < r.stdout.index('position error')
    assert set(d['topics']['/clock']) == {'type', 'count', 'bytes', 'first_s', 'last_s', 'rate_hz',
                                         'nominal_period_s', 'max_gap_s', 'gaps',
                                         'time_base', 'duplicates', 'out_of_order'}
    e_p = expected_errors(tr)[0]
    np.testing.assert_allclose(pe['rms'], rms(e_p), rtol=1e-9)


def test_cli_figures_and_no_overwrite(flight, tmp_path):
    path, _ = flight
    out = tmp_path / 'figs'
    r = run_cli(path, '-o', out)
    assert r.returncode == 0, r.stderr
    from quad_record.plots import FIGURES
    assert 'rates.png' in FIGURES and len(FIGURES) == 6
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 5000
    html = (out / 'index.html').read_text()
    assert html.count('data:image/png;base64,') == len(FIGURES) and 'pos RMS norm' in html
    # the page holds the topic table and says the synthetic file has no recorded parameters
    assert '<h2>topics</h2>' in html and '/quad1/odom_ned' in html and 'stamps' in html
    assert 'recorded parameters</h2><p>none in this recording' in html
    assert f'Flight analysis: {path.name} | scenario - | vehicle crazyflie' in html
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    r2 = run_cli(path, '-o', out)
    assert_one_line_error(r2, 1, 'exists')
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before   # nothing written over
    (out / 'mine.txt').write_text('keep')
    r3 = run_cli(path, '-o', out, '--overwrite')
    assert r3.returncode == 0 and (out / 'mine.txt').read_text() == 'keep'


def test_series_carry_the_feed_forward_body_rates_and_thrust(flight):
    """The figures' feed-forward: the synthetic setpoints carry omega_frd_des = (0, 0, w)
    and thrust = the vehicle's weight; the commanded thrust is k_f sum w_cmd^2."""
    from quad_core.vehicle import load_vehicle
    path, tr = flight
    s = analyze_recording(path).series
    veh, w = load_vehicle(CFG.vehicle), CFG.omega_radps
    a = s.attitude
    assert a.shape[1] == 14 and len(a) > 100
    np.testing.assert_allclose(a[:, 10:13], np.tile([0.0, 0.0, w], (len(a), 1)), atol=1e-12)
    np.testing.assert_allclose(a[:, 13], veh.weight_n, rtol=1e-12)
    np.testing.assert_array_equal(s.thrust_cmd[:, 0], s.motors[:, 0])
    np.testing.assert_allclose(s.thrust_cmd[:, 1], veh.k_f * np.sum(s.motors[:, 1:] ** 2, axis=1),
                               rtol=1e-12)


@pytest.mark.parametrize('args, code, words', [
    (['--match-tolerance', '-1'], 2, '--match-tolerance: must be a finite number >= 0, got -1'),
    (['--sat-tol', 'nan'], 2, '--sat-tol'),
    (['-o', '{file}'], 1, 'exists and is a file, not a directory'),
])
def test_cli_option_mistakes_are_one_line_with_the_documented_status(flight, tmp_path, args,
                                                                    code, words):
    """Issue 17's small items: an option value out of range is a usage mistake (2, as the
    docs say); -o naming an existing file says so (it is not 'output directory exists')."""
    path, _ = flight
    f = tmp_path / 'a_file.txt'
    f.write_text('mine')
    r = run_cli(path, *[a.format(file=f) for a in args])
    assert_one_line_error(r, code, words)
    assert f.read_text() == 'mine'


def test_cli_compare(flight, worse_flight, tmp_path):
    (a, ta), (b, tb) = flight, worse_flight
    r = run_cli(a, '--compare', b, '--json', '-o', tmp_path / 'cmp')
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d['schema'] == 'quad_flight.compare/2'
    pa = d['a']['tracking']['position_error_m']['rms_norm']
    pb = d['b']['tracking']['position_error_m']['rms_norm']
    ea, eb = expected_errors(ta)[0], expected_errors(tb)[0]
    assert pa == pytest.approx(np.sqrt(np.mean(np.sum(ea ** 2, axis=1))), rel=1e-9)
    assert pb == pytest.approx(np.sqrt(np.mean(np.sum(eb ** 2, axis=1))), rel=1e-9)
    assert d['diff']['pos RMS norm [m]'] == pytest.approx(pb - pa)
    page = (tmp_path / 'cmp' / 'index.html').read_text()
    assert page.count('<img') == 6
    assert f'A: {a}' in page and f'B: {b}' in page and '<h2>topics of B</h2>' in page
    t = run_cli(a, '--compare', b)
    assert t.returncode == 0
    row = next(x for x in t.stdout.splitlines() if x.startswith('pos RMS norm'))
    assert f'{pa:.4g}' in row and f'{pb:.4g}' in row


# ---------------------------------------------------------------------------
# recordings in other layouts
# ---------------------------------------------------------------------------

def test_rosbag2_directory_and_absolute_topics(rec_dir, flight):
    """A rosbag2 directory (metadata.yaml + split .mcap files) of a recording made without
    namespace: same results as for the file."""
    cfg = SyntheticFlight(duration_s=0.5, namespace='')
    d = rec_dir / 'bagdir'
    d.mkdir()
    tr = write_synthetic_flight(d / 'bagdir_0.mcap', cfg)
    (d / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n'
        '  relative_file_paths:\n    - bagdir_0.mcap\n  compression_format: ""\n'
        '  compression_mode: ""\n')
    r = analyze_recording(d)
    assert r.namespace == '' and '/odom_ned' in r.topics
    assert r.tracking.matched['exact'] == len(tr.t_ns)
    np.testing.assert_allclose(r.tracking.position_error_m.rms, rms(expected_errors(tr)[0]), rtol=1e-9)
    # a directory without metadata.yaml but with .mcap files works too
    d2 = rec_dir / 'plain_dir'
    d2.mkdir()
    shutil.copy(d / 'bagdir_0.mcap', d2 / 'x.mcap')
    assert analyze_recording(d2).messages == r.messages
    # split bag: two files listed in metadata.yaml, read in that order (channel ids per file)
    d4 = rec_dir / 'split_dir'
    d4.mkdir()
    t1 = write_synthetic_flight(d4 / 'split_0.mcap', SyntheticFlight(duration_s=0.3, t0_s=10.0))
    t2 = write_synthetic_flight(d4 / 'split_1.mcap', SyntheticFlight(duration_s=0.3, t0_s=10.3))
    (d4 / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  storage_identifier: mcap\n'
                                      '  relative_file_paths: [split_0.mcap, split_1.mcap]\n')
    rs = analyze_recording(d4)
    assert rs.messages == sum(t1.counts.values()) + sum(t2.counts.values())
    assert rs.tracking.matched['exact'] == len(t1.t_ns) + len(t2.t_ns)
    assert rs.topics['/quad1/odom_ned'].gaps == 0     # continuous across the split
    # sqlite3 bags are refused with a clear message
    d3 = rec_dir / 'sqlite_dir'
    d3.mkdir()
    (d3 / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n')
    assert_one_line_error(run_cli(d3), 1, 'sqlite3')


def test_recording_with_other_writer(rec_dir):
    """A file written by mcap-ros2-support (different library, uncompressed chunks, its own
    CDR encoder) with schema text that differs from ours."""
    from mcap_ros2.writer import Writer as Ros2Writer
    from quad_record.msgdefs import full_definition
    path = rec_dir / 'other.mcap'
    with open(path, 'wb') as f:
        w = Ros2Writer(f)
        sch = w.register_msgdef('nav_msgs/Odometry', full_definition('nav_msgs/msg/Odometry').text)
        sch_js = w.register_msgdef('sensor_msgs/JointState', full_definition('sensor_msgs/msg/JointState').text)
        for i in range(50):
            stamp = {'sec': 3, 'nanosec': i * 2_000_000}
            w.write_message('/v/odom_ned', sch, {
                'header': {'stamp': stamp, 'frame_id': 'map_ned'}, 'child_frame_id': 'base_link_frd',
                'pose': {'pose': {'position': {'x': 0.0, 'y': 0.0, 'z': -1.0},
                                  'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}}},
                log_time=3_000_000_000 + i * 2_000_000)
            w.write_message('/v/motor_speeds', sch_js, {
                'header': {'stamp': stamp}, 'name': ['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3'],
                'velocity': [2500.0, 1000.0, 1000.0, 1000.0]}, log_time=3_000_000_000 + i * 2_000_000)
        w.finish()
    # mcap-ros2-support names schemas 'nav_msgs/Odometry' (no /msg/): a type we do not decode
    r = analyze_recording(path)
    assert r.topics['/v/odom_ned'].count == 50
    assert not r.complete and any('expected nav_msgs/msg/Odometry' in p for p in r.problems)


# ---------------------------------------------------------------------------
# damaged / wrong inputs: one line on stderr, non-zero exit, no traceback
# ---------------------------------------------------------------------------

def test_truncated_mid_chunk_gives_partial_results(flight, tmp_path):
    path, tr = flight
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    mid = chunks[len(chunks) // 2]
    assert len(chunks) > 3
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:mid.chunk_start_offset + mid.chunk_length // 2])   # mid-chunk
    rec = Recording(cut)
    n = sum(1 for _ in rec.messages())
    assert rec.truncation is not None and rec.truncation.in_chunk and not rec.truncation.data_complete
    assert 0 < n < sum(tr.counts.values())
    r = run_cli(cut, '--json')
    assert_one_line_error(r, 3, 'truncated')
    d = json.loads(r.stdout)           # partial results are still reported
    assert d['complete'] is False and d['messages'] == n
    assert d['tracking']['matched']['exact'] > 0
    assert 'truncated' in d['problems'][0]


def test_truncated_in_summary_reads_all_messages(flight, tmp_path):
    path, tr = flight
    data = path.read_bytes()
    cut = tmp_path / 'cut_summary.mcap'
    cut.write_bytes(data[:-40])        # footer + part of the summary gone
    rec = Recording(cut)
    n = sum(1 for _ in rec.messages())
    assert n == sum(tr.counts.values()) and rec.truncation.data_complete
    assert_one_line_error(run_cli(cut), 3, 'all messages were read')


@pytest.mark.parametrize('case', ['empty', 'not_mcap', 'directory', 'missing', 'tiny_cut',
                                  'junk_after_magic', 'corrupt_chunk', 'unknown_types',
                                  'bad_vehicle', 'ambiguous_ns'])
def test_bad_inputs_one_line_error(case, flight, tmp_path):
    path, _ = flight
    args = []
    code, want = 1, ''
    if case == 'empty':
        p = tmp_path / 'e.mcap'
        p.write_bytes(b'')
        want = 'empty'
    elif case == 'not_mcap':
        p = tmp_path / 'x.mcap'
        p.write_text('hello, this is not MCAP\n' * 10)
        want = 'not an MCAP file'
    elif case == 'directory':
        p = tmp_path / 'dir'
        p.mkdir()
        (p / 'notes.txt').write_text('x')
        want = 'no .mcap'
    elif case == 'missing':
        p = tmp_path / 'nope.mcap'
        want = 'no such file'
    elif case == 'tiny_cut':
        p = tmp_path / 't.mcap'
        p.write_bytes(path.read_bytes()[:20])
        want = 'truncated'
    elif case == 'junk_after_magic':           # issue 17: corrupt, not 'truncated'
        p = tmp_path / 'j.mcap'
        p.write_bytes(path.read_bytes()[:8] + bytes(range(7, 207)))
        want = 'not a header'
    elif case == 'corrupt_chunk':
        b = bytearray(path.read_bytes())
        # zstd-compressed chunk data: overwrite bytes inside the first chunk
        from mcap.reader import make_reader
        with open(path, 'rb') as f:
            big = max(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_length)
        assert big.compression == 'zstd'
        # the compressed records start after the chunk's fixed fields: opcode + length (9),
        # start / end time, uncompressed size (3 x 8), crc (4), the compression name (4 + 4)
        # and the records' length (8)
        data = big.chunk_start_offset + 9 + 24 + 4 + 4 + len(big.compression) + 8
        b[data:data + 100] = b'\xff' * 100
        p = tmp_path / 'c.mcap'
        p.write_bytes(bytes(b))
        want = 'decompress'
    elif case == 'unknown_types':
        p = _unknown_types_recording(tmp_path)
        code, want = 3, 'foo_msgs'
    elif case == 'bad_vehicle':
        p = path
        args = ['--vehicle', 'no_such_vehicle']
        want = 'no such vehicle'
    elif case == 'ambiguous_ns':
        p = tmp_path / 'two_ns.mcap'
        with BagWriter(p, BagWriterOptions(compression=CompressionType.NONE)) as bag:
            for ns in ('/a', '/b'):
                bag.add_topic(TopicInfo(f'{ns}/odom_ned', 'nav_msgs/msg/Odometry'))
                bag.write(f'{ns}/odom_ned', bytes(4), 1)
        want = '--namespace'
    r = run_cli(p, *args)
    assert_one_line_error(r, code, want)


def _unknown_types_recording(d: Path) -> Path:
    """A short recording whose odom_ned and setpoint have types nobody knows, plus an
    extra topic of an unknown type."""
    p = d / 'unknown.mcap'
    write_synthetic_flight(p, SyntheticFlight(
        duration_s=0.2, type_overrides={'odom_ned': 'foo_msgs/msg/Odometry',
                                        'setpoint': 'bar_msgs/msg/Setpoint'},
        extra_topics=(('/quad1/weird', 'weird_msgs/msg/Thing'),)))
    return p


def test_unknown_types_partial_report(tmp_path):
    r = analyze_recording(_unknown_types_recording(tmp_path))
    assert not r.complete
    assert r.topics['/quad1/odom_ned'].count == 100       # still counted
    assert r.topics['/quad1/weird'].count == 1            # unknown extra topic: counted, no problem
    assert not any('weird' in x for x in r.problems)
    assert r.motors is not None and r.motors.n == 100     # decodable topics are analysed


def test_permission_denied(flight):
    path, _ = flight
    d = Path(tempfile.mkdtemp(prefix='qa_perm_'))
    try:
        os.chmod(d, 0o755)
        p = d / 'locked.mcap'
        shutil.copy(path, p)
        os.chmod(p, 0)
        if os.geteuid() == 0:
            # root reads any file: drop to 'nobody' inside the child after importing
            # everything (the interpreter lives under /root, which nobody cannot read).
            code = ('import os, sys, locale, gettext, yaml, mcap.reader, quad_record.analyze as a, '
                    'quad_core.vehicle, rclpy.serialization; a._parser().format_help(); '
                    'os.setgid(65534); os.setuid(65534); '
                    f'sys.exit(a.main([{str(p)!r}]))')
            r = subprocess.run([PY, '-c', code], capture_output=True, text=True, timeout=60)
        else:
            r = run_cli(p)
        assert_one_line_error(r, 1, 'permission denied')
    finally:
        shutil.rmtree(d, ignore_errors=True)


# ---------------------------------------------------------------------------
# fast decoder and batch math against the exact / scalar references
# ---------------------------------------------------------------------------


_f = st.floats(-1e6, 1e6, allow_nan=False)
_name = st.text(st.characters(codec='utf-8', exclude_characters='\x00'), max_size=9)
_unit = st.tuples(_f, _f, _f, _f).filter(lambda q: sum(x * x for x in q) > 1e-6).map(
    lambda q: tuple(x / np.sqrt(sum(y * y for y in q)) for x in q))
_stamp = st.tuples(st.integers(0, 2 ** 31 - 1), st.integers(0, 999_999_999))
# a valid message, or one with exactly one defect (None = valid)
_mutation = st.sampled_from([None] * 6 + ['frame', 'child', 'quat_far', 'quat_near', 'nan',
                                          'prefix', 'names', 'size', 'negative', 'order'])

_EXACT = MessageDecoder()
_FAST = FastDecoder()


def _set_stamp(h, s):
    h.stamp.sec, h.stamp.nanosec = s


def _both(method, b):
    """Row of the fast and of the exact decoder, or 'rejected'."""
    out = []
    for dec in (_FAST, _EXACT):
        try:
            out.append(getattr(dec, method)(b))
        except (ValueError, struct.error):
            out.append('rejected')
    return out


def _q(q, mut):
    # slightly off unit norm is accepted (and normalised), far off rejected
    k = {'quat_far': 1.01, 'quat_near': 1.0 + 5e-4}.get(mut, 1.0)
    return tuple(x * k for x in q)


@settings(max_examples=80)
@given(_stamp, st.lists(_f, min_size=9, max_size=9), _unit, _mutation, _name)
def test_fast_odometry_agrees_with_exact(stamp, vals, q, mut, junk):
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    m = Odometry()
    _set_stamp(m.header, stamp)
    m.header.frame_id = {'frame': 'map' + junk, 'prefix': junk + '/map_ned'}.get(mut, 'map_ned')
    m.child_frame_id = 'base_link' if mut == 'child' else 'base_link_frd'
    p = m.pose.pose.position
    p.x, p.y, p.z = vals[0], vals[1], float('nan') if mut == 'nan' else vals[2]
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = _q(q, mut)
    m.pose.covariance = [float(i) for i in range(36)]
    t = m.twist.twist
    t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = vals[3:9]
    fr, er = _both('odom_row', serialize_message(m))
    assert (fr == 'rejected') == (er == 'rejected'), (fr, er)
    event('accepted' if fr != 'rejected' else 'rejected')
    if fr != 'rejected':
        assert fr[0] == er[0] == stamp[0] * 1_000_000_000 + stamp[1]
        assert fr[1:4] == er[1:4] and fr[8:] == er[8:]
        np.testing.assert_allclose(fr[4:8], er[4:8], rtol=0, atol=1e-15)


@settings(max_examples=80)
@given(_stamp, _name, st.permutations(['rotor_0', 'rotor_1', 'rotor_2', 'rotor_3']),
       st.lists(st.floats(0, 3000), min_size=4, max_size=4), st.integers(0, 3), _mutation)
def test_fast_joint_state_agrees_with_exact(stamp, frame, names, vel, npos, mut):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    m = JointState()
    _set_stamp(m.header, stamp)
    m.header.frame_id = frame
    m.name = {'names': names[:3] + ['rotor_9'], 'size': names[:3]}.get(mut, list(names))
    m.position = [1.0] * npos
    m.velocity = {'negative': [-1.0] + vel[1:], 'nan': [float('nan')] + vel[1:],
                  'size': vel[:3]}.get(mut, vel)
    b = serialize_message(m)
    for _ in range(2):          # second time: the cached names block
        fr, er = _both('motor_row', b)
        assert fr == er
    event('accepted' if fr != 'rejected' else 'rejected')
    if mut in (None, 'frame', 'child', 'quat_far', 'quat_near', 'prefix', 'order'):
        assert fr[1:] == tuple(vel[names.index(n)] for n in ('rotor_0', 'rotor_1', 'rotor_2', 'rotor_3'))
    else:
        assert fr == 'rejected'


@settings(max_examples=80)
@given(_stamp, st.lists(st.tuples(st.integers(1, 10 ** 9), st.lists(_f, min_size=16, max_size=16),
                                  _unit), min_size=1, max_size=3), _mutation, st.integers(0, 2))
def test_fast_trajectory_agrees_with_exact(stamp, points, mut, which):
    from geometry_msgs.msg import Transform, Twist
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
    m = MultiDOFJointTrajectory()
    _set_stamp(m.header, stamp)
    m.header.frame_id = {'frame': 'map', 'prefix': 'uav1/map_ned'}.get(mut, 'map_ned')
    m.joint_names = ['base_link_frd'] if mut == 'names' else ['base_link_frd', 'flat_derivatives']
    off = 0
    which = min(which, len(points) - 1)
    for i, (dt, v, q) in enumerate(points):
        bad = i == which
        off += dt
        pt = MultiDOFJointTrajectoryPoint()
        for k in range(1 if bad and mut == 'size' else 2):
            tr = Transform()
            tr.translation.x, tr.translation.y, tr.translation.z = v[0:3] if k == 0 else v[13:16]
            tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w = \
                _q(q, mut if bad else None) if k == 0 else (0.0, 0.0, 0.0, 1.0)
            pt.transforms.append(tr)
        for k in range(2):
            tw = Twist()
            tw.linear.x, tw.linear.y, tw.linear.z = v[3:6]
            tw.angular.x, tw.angular.y, tw.angular.z = v[6:9]
            if bad and mut == 'nan':
                tw.angular.y = float('nan')
            pt.velocities.append(tw)
        for k in range(2):
            tw = Twist()
            tw.linear.x, tw.linear.y, tw.linear.z = v[9:12] if k == 0 else (
                (-1.0 if bad and mut == 'negative' else 1.0) * abs(v[12]), 0.0, 0.0)
            tw.angular.z = v[12]
            pt.accelerations.append(tw)
        o = 0 if bad and mut == 'order' and i > 0 else off
        pt.time_from_start.sec, pt.time_from_start.nanosec = o // 10 ** 9, o % 10 ** 9
        m.points.append(pt)
    fr, er = _both('setpoint_points', serialize_message(m))
    assert (fr == 'rejected') == (er == 'rejected'), (mut, fr, er)
    event('accepted' if fr != 'rejected' else 'rejected')
    if fr != 'rejected':
        (fs, fp), (es, ep) = fr, er
        assert fs == es and [p.t_ns for p in fp] == [p.t_ns for p in ep]
        for a, e in zip(fp, ep):
            np.testing.assert_allclose(a.row, e.row, rtol=1e-15, atol=1e-300)
            assert a.row[13] == e.row[13] == e.setpoint.flat.yaw_rad
            assert list(a.row[14:17]) == list(e.setpoint.omega_frd_des_radps)
            assert a.row[17] == e.setpoint.thrust_n and len(a.row) == 18


def test_fast_plan_and_clock_match_exact():
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    c = Clock()
    c.clock.sec, c.clock.nanosec = 12, 345
    b = serialize_message(c)
    assert _FAST.clock_ns(b) == _EXACT.clock_ns(b) == 12_000_000_345
    m = PathMsg()
    m.header.frame_id = 'map'
    rng = np.random.default_rng(1)
    for i in range(7):
        ps = PoseStamped()
        ps.header.frame_id = 'x' * i
        ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = rng.normal(size=3).tolist()
        m.poses.append(ps)
    b = serialize_message(m)
    np.testing.assert_array_equal(_FAST.plan_ned(b), _EXACT.plan_ned(b))
    # ENU (x East, y North, z Up) -> NED
    assert _FAST.plan_ned(b)[3].tolist() == [m.poses[3].pose.position.y, m.poses[3].pose.position.x,
                                              -m.poses[3].pose.position.z]
    with pytest.raises((ValueError, struct.error)):
        _FAST.odom_row(b[:40])


def test_exact_decoder_gives_same_report(flight):
    path, _ = flight
    a = analyze_recording(path).to_dict()
    b = analyze_recording(path, AnalysisOptions(fast_decode=False)).to_dict()
    # the quaternions are normalised in a different order: last-digit differences only
    ta, tb = a.pop('tracking'), b.pop('tracking')
    assert a == b

    def close(x, y):
        if isinstance(x, dict):
            assert x.keys() == y.keys()
            for k in x:
                close(x[k], y[k])
        elif isinstance(x, list):
            assert len(x) == len(y)
            for u, v in zip(x, y):
                close(u, v)
        elif isinstance(x, float):
            assert x == pytest.approx(y, rel=1e-12, abs=1e-15)
        else:
            assert x == y
    close(ta, tb)


def test_progress_bar_only_when_asked(flight):
    path, _ = flight
    r = run_cli(path, '--json', '--progress')
    assert r.returncode == 0
    assert 'analyze [' in r.stderr and '100.0%' in r.stderr
    assert json.loads(r.stdout)['complete'] is True
