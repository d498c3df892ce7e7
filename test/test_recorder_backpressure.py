"""Issue 9, recording complete under CPU starvation: lockstep waits for a stalled recorder.

A lockstep hover (simulator, planner, controller as processes) with a recorder that is
frozen with SIGSTOP for STALL_S of wall time, long enough for the graph to run more than
the recorder's 1000-sample queues ahead of it, then resumed with SIGCONT:

* ``wait_for_recorders`` on (the default): the simulator stops within
  recorder_max_lead_steps (+ one report period) of the recorder's last report, holds the
  flight while it is frozen, and goes on when it reports again; the recording has every
  odom_ned, /clock and motor_speeds stamp from its first to its last.
* off: the same stall loses messages (the control: the check above can fail).
* a recorder killed with SIGKILL holds the flight for recorder_timeout_s only: the
  simulator says it no longer waits for it and flies on.
"""
from __future__ import annotations

import os
import signal
import time

import pytest

from helpers_ros import NS, WAIT_S, World, cdr_stamp_ns, exe, node_argv, reliable

from quad_ros.recorder_gate import PROGRESS_TOPIC

DT_NS = 2_000_000
LEAD_STEPS = 200
STALL_S = 4.0
QUEUE = 1000
TOPICS = ('/odom_ned', '/clock', '/motor_speeds')


def _graph(tmp, sim_params):
    w = World(tmp)
    try:
        _start(w, tmp, sim_params)
    except BaseException:
        w.close()                     # the caller's finally is not reached
        raise
    return w


def _start(w, tmp, sim_params):
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Header
    w.probe.subscribe('/odom_ned', Odometry, reliable(20000), raw=True, key='odom_ned')
    w.probe.subscribe(PROGRESS_TOPIC, Header, reliable(1000), key='progress')
    w.start('controller', node_argv('controller_node', 'hover'))
    w.start('planner', node_argv('planner_node', 'hover'))
    w.start('rec', exe('recorder') + ['--ros-args', '-p', f'output:={tmp / "rec.mcap"}',
                                      '-p', 'discovery_period_s:=0.1',
                                      '-p', 'topics:=[' + ', '.join(TOPICS) + ']'])
    w.probe.wait_graph({'controller', 'planner', 'recorder'}, [('/motor_speeds', 'recorder')],
                       procs=w.alive())
    w.start('sim', node_argv('dynamics_node', 'hover', {
        'recorder_max_lead_steps': LEAD_STEPS, **sim_params}))
    # the recorder subscribes to the simulator's topics once it sees their publisher
    w.probe.wait_graph({'dynamics_node'}, [(t, 'recorder') for t in TOPICS], procs=w.alive())


def _latest(w):
    with w.probe.cv:
        m = w.probe.msgs['odom_ned']
        return cdr_stamp_ns(m[-1][1]) if m else -1


def _reported(w, until):
    """The latest progress stamp [ns] the recorder reported up to wall time ``until``."""
    with w.probe.cv:
        return max((m.stamp.sec * NS + m.stamp.nanosec for t, m in w.probe.msgs['progress']
                    if t <= until), default=-1)


def _recorded(path, topic):
    from quad_record.reader import Recording
    return [cdr_stamp_ns(m.data) for m in Recording(path).messages(topics={topic})]


def _gaps(stamps):
    s = sorted(set(stamps))
    return [(a, b) for a, b in zip(s, s[1:]) if b - a != DT_NS]


@pytest.mark.parametrize('wait', [True, False], ids=['waits', 'control_no_wait'])
def test_stalled_recorder_delays_the_lockstep_and_loses_nothing(tmp_path, wait, capsys):
    w = _graph(tmp_path, {'wait_for_recorders': wait, 'recorder_timeout_s': 60.0})
    probe = w.probe
    try:
        probe.wait_until(lambda: _latest(w) >= 2 * NS, WAIT_S, '2 s of flight', w.alive())
        # The stall is of a recorder that is recording every topic (without back-pressure
        # the flight does not wait for a recorder's start either: a CI run froze one that
        # had taken /motor_speeds only, and its file held no state)
        probe.wait_until(lambda: all(probe.said('recorder', f'first message on {t}')
                                     for t in TOPICS), WAIT_S,
                         'the recorder taking every topic', w.alive())
        if wait:
            probe.wait_until(lambda: probe.said('dynamics_node', 'reports progress'), WAIT_S,
                             'the simulator hearing the recorder', w.alive())
        os.kill(w.procs['rec'].pid, signal.SIGSTOP)
        t_stop = _latest(w)
        try:
            # The measurement window: how far the flight gets while the recorder is frozen.
            end = time.monotonic() + STALL_S
            probe.wait_until(lambda: time.monotonic() >= end, STALL_S + 5, 'the stall')
            t_resume = _latest(w)
        finally:
            os.kill(w.procs['rec'].pid, signal.SIGCONT)
        ahead = (t_resume - t_stop) // DT_NS
        # how far the flight got past the recorder's last report before the freeze
        past_report = (t_resume - _reported(w, end)) // DT_NS
        probe.wait_until(lambda: _latest(w) >= t_resume + NS, WAIT_S,
                         '1 s of flight after the stall', w.alive())
        codes = w.stop(['sim'])
        codes.update(w.stop(['rec', 'planner', 'controller']))
        assert codes == {'sim': 0, 'rec': 0, 'planner': 0, 'controller': 0}, codes
        path = tmp_path / 'rec.mcap'
        got = {t: _recorded(path, t) for t in TOPICS}
        gaps = {t: _gaps(s) for t, s in got.items()}
        lost = {t: sum((b - a) // DT_NS - 1 for a, b in g) for t, g in gaps.items()}
        with capsys.disabled():
            print(f'\n[{"waits" if wait else "no wait"}] recorder frozen {STALL_S:g} s: the '
                  f'flight went {ahead} steps on meanwhile, {past_report} past the recorder\'s '
                  'last report; recorded '
                  + ', '.join(f'{t} {len(s)} ({lost[t]} missing)' for t, s in got.items()))
        assert all(len(s) > 500 for s in got.values()), (
            {t: len(s) for t, s in got.items()}, w.procs['rec'].tail())
        if wait:
            # the simulator steps from t_k only while t_k is within the lead of the report
            assert 0 < past_report <= LEAD_STEPS + 1, past_report
            assert gaps == {t: [] for t in TOPICS}, {t: g[:3] for t, g in gaps.items()}
            assert probe.said('dynamics_node', 'waiting for recorder /recorder')
            assert not probe.said('dynamics_node', 'not waiting for it')
        else:
            if ahead <= QUEUE + 100:
                pytest.skip(f'the graph ran only {ahead} steps in {STALL_S} s: too slow to '
                            f'overrun the {QUEUE}-sample queues')
            assert any(lost.values()), 'without back-pressure the stall should lose messages'
    finally:
        w.close()


def test_killed_recorder_holds_the_flight_only_for_its_timeout(tmp_path):
    timeout_s = 1.0
    w = _graph(tmp_path, {'recorder_timeout_s': timeout_s})
    probe = w.probe
    try:
        probe.wait_until(lambda: probe.said('dynamics_node', 'reports progress'), WAIT_S,
                         'the simulator hearing the recorder', w.alive())
        probe.wait_until(lambda: _latest(w) >= 1 * NS, WAIT_S, '1 s of flight', w.alive())
        killed = time.monotonic()
        w.procs['rec'].kill9()
        probe.wait_until(lambda: probe.said('dynamics_node', 'not waiting for it', killed),
                         WAIT_S, 'the simulator forgetting the killed recorder', w.alive())
        said = probe.said_at('dynamics_node', 'not waiting for it', killed)
        t = _latest(w)
        probe.wait_until(lambda: _latest(w) >= t + NS, WAIT_S, '1 s of flight after it',
                         w.alive())
        print(f'\nkilled recorder forgotten {said - killed:.2f} s after the kill '
              f'(timeout {timeout_s:g} s)')
        assert timeout_s <= said - killed < timeout_s + 10.0
        assert not probe.said('dynamics_node', 'failsafe')
        codes = w.stop(['sim', 'planner', 'controller'])
        assert codes == {'sim': 0, 'planner': 0, 'controller': 0}, codes
    finally:
        w.close()
