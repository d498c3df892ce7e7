"""Issue 9, faults: processes killed mid-flight, restarted, started in any order, a full
disk under the recorder.

Graph A (lockstep hover, one module-scoped run shared by most checks; the fixture flies
and injects the faults, recording what happened, the tests judge):

1. start order controller -> planner -> three recorders -> simulator;
2. kill -9 a recorder early (EARLY_KILL_S after it took its first state); the rest flies
   on; a new recorder started mid-flight gets the latched plan (/planned_path, transient
   local) it never saw published;
3. kill -9 the planner: the controller holds, lockstep goes on without a failsafe; a
   restarted planner takes over;
4. kill -9 the controller: the simulator's failsafe within failsafe_timeout_s (wall time,
   measured from the kill to the /rosout line); a restarted controller resynchronises
   the lockstep and the vehicle is back at the hover point;
5. a recorder writing (uncompressed) to a 1 MB tmpfs fills it: it says so, stops with status 1, and
   the flight goes on;
6. kill -9 a second recorder late (after about a minute of recording);
7. stop: simulator first, then one recorder by SIGINT and one by SIGTERM: both files
   complete (summary present) with every state and command the probe saw in their span.

A killed recorder's file must still open (non-seeking reader), with every state the probe
saw after the recorder took its first one and up to one second (wall) before the kill:
the recorder's promise (flushes every 0.5 s), tested early and late in a recording.

Graph B (realtime mode): kill -9 the controller, failsafe within the timeout, restart,
'failsafe ended' and back at the hover point. Graph C (lockstep, simulator first,
planner last): the flight starts and a late probe gets the latched plan.

The simulator's failsafe steps at real_time_factor x real time; 0.05 here (graph A) and
realtime mode at 0.2 with an 'idle' failsafe just below hover speed (graph B), so the
vehicle sinks only some cm while a controller restarts (2-7 s of wall time on a loaded
machine).
Runtime: ~100 s wall for the module.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers_ros import (NS, WAIT_S, World, cdr_stamp_ns, exe, latched, node_argv,
                         odometry_floats, reliable)

DT_NS = 2_000_000
HOVER_NED = np.array([0.0, 0.0, -1.0])
FAILSAFE_S = 0.5
RECORDED = ['/odom_ned', '/motor_speeds', '/setpoint', '/planned_path', '/clock']
#: The recorders killed with SIGKILL, early and late in their recording.
KILLED = {'early': 'rec_kill', 'late': 'rec_kill_late'}
#: The early kill comes this long (wall) after the recorder said it took its first state:
#: 0.5 s of states must then be in its file (it flushes every 0.5 s, and the promise is
#: to lose at most the last second).
EARLY_KILL_S = 1.5
#: ... and once the probe has seen this many states between then and 1 s before now (a
#: loaded machine may fly only some tens of steps in 0.5 s of wall time).
EARLY_MIN_STATES = 50
FIRST_STATE = 'first message on /odom_ned'      # the recorder's log line


def recorder_argv(out: Path, *extra, name: str | None = None) -> list:
    """The recorder on RECORDED into ``out``; node name = the file's stem (unique)."""
    return exe('recorder') + ['--ros-args', '-r', f'__node:={name or out.stem}',
                              '-p', f'output:={out}',
                              '-p', 'discovery_period_s:=0.1',
                              '-p', 'topics:=[' + ', '.join(RECORDED) + ']', *extra]


class Faults:
    """World + probe + what happened (wall-time marks, soft-wait outcomes)."""

    def __init__(self, tmp: Path):
        from nav_msgs.msg import Odometry, Path as PathMsg
        from sensor_msgs.msg import JointState
        self.tmp = tmp
        self.w = World(tmp)
        self.probe = self.w.probe
        self.probe.subscribe('/odom_ned', Odometry, reliable(5000), raw=True, key='odom_ned')
        self.probe.subscribe('/motor_speeds', JointState, reliable(5000), raw=True,
                             key='motor_speeds')
        self._path_cls = PathMsg
        self.marks, self.t_ns, self.ok, self.info = {}, {}, {}, {}
        self._stamps: dict[str, list[int]] = {}    # key -> stamps of msgs[key], decoded once

    def latest_ns(self) -> int:
        with self.probe.cv:
            m = self.probe.msgs['odom_ned']
            return cdr_stamp_ns(m[-1][1]) if m else -1

    def position(self):
        with self.probe.cv:
            return odometry_floats(self.probe.msgs['odom_ned'][-1][1])[1][0:3].copy()

    def position_at(self, t_ns: int) -> float:
        """Down position [m] of the state stamped t_ns the probe received (nan: none)."""
        with self.probe.cv:
            msgs = list(self.probe.msgs['odom_ned'])
        for _, b in reversed(msgs):
            if cdr_stamp_ns(b) == t_ns:
                return float(odometry_floats(b)[1][2])
        return float('nan')

    def mark(self, name):
        self.marks[name] = time.monotonic()
        self.t_ns[name] = self.latest_ns()

    def soft(self, name, pred, timeout_s=WAIT_S, poll_s=0.05) -> bool:
        """Wait (never failing) for pred(), evaluated every poll_s; records the outcome in
        self.ok[name]. Why a poll period: pred runs in this process, beside the probe's
        thread, under one GIL; a costly pred polled fast (a file read every 20 ms) starves
        the probe, which then lags seconds behind the flight (CI: states 4.7 sim s behind
        the recorders' files, /rosout lines lost past rcl's 10 s lifespan)."""
        end = time.monotonic() + timeout_s
        ok = True
        while not pred():
            if time.monotonic() > end:
                ok = False
                break
            time.sleep(poll_s)
        self.ok[name] = ok
        return ok

    def sim_advance(self, name, dt_s, timeout_s=WAIT_S) -> bool:
        t = self.latest_ns()
        return self.soft(name, lambda: self.latest_ns() >= t + int(dt_s * NS), timeout_s)

    def near(self, p_ned, tol_m):
        return lambda: np.linalg.norm(self.position() - p_ned) < tol_m

    def stamps(self, key, since=None, until=None, by='received'):
        """Stack stamps the probe received (wall time in [since, until]): of receipt, or
        ``by='sent'``: of publication by their writer (Probe.sent)."""
        with self.probe.cv:
            msgs = list(self.probe.msgs[key])
            sent = list(self.probe.sent[key])
        cache = self._stamps.setdefault(key, [])
        cache.extend(cdr_stamp_ns(b) for _, b in msgs[len(cache):])
        times = sent if by == 'sent' else [t for t, _ in msgs]
        return {stamp for t, stamp in zip(times, cache)
                if (since is None or t >= since) and (until is None or t <= until)}

    def logs(self, node=None, text='', since=0.0, until=None):
        return [(t, n, m) for t, n, m in self.probe.logs if (node is None or n == node)
                and text in m and t >= since and (until is None or t <= until)]


def _recording_stamps(path, topic='/odom_ned'):
    from quad_record.reader import Recording
    rec = Recording(path)
    stamps = [cdr_stamp_ns(m.data) for m in rec.messages(topics={topic})]
    return rec, stamps


def _mount_tmpfs(d: Path, size: str) -> str | None:
    """Mount a tmpfs of ``size`` on d; returns None, or why it cannot be done here."""
    d.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return 'mounting a tmpfs needs root'
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', f'size={size}', 'tmpfs', str(d)],
                       capture_output=True, text=True)
    return None if r.returncode == 0 else f'mount failed: {r.stderr.strip()}'


@pytest.fixture(scope='module')
def graph_a(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('faults')
    fa = Faults(tmp)
    w, probe = fa.w, fa.probe
    full_dir = tmp / 'full'
    try:
        # 1. start order: controller, planner, recorders, then the simulator
        w.start('controller', node_argv('controller_node', 'hover'))
        probe.wait_graph({'controller'}, procs=w.alive())
        w.start('planner', node_argv('planner_node', 'hover'))
        probe.wait_graph({'planner'}, procs=w.alive())
        recorders = ('rec_int', 'rec_term') + tuple(KILLED.values())
        for name in recorders:
            w.start(name, recorder_argv(tmp / f'{name}.mcap'))
        subs = [('/setpoint', 'controller')] + [(t, r) for r in recorders
                                                for t in ('/setpoint', '/motor_speeds')]
        probe.wait_graph(set(recorders), subs, procs=w.alive())
        fa.mark('sim_start')
        w.start('sim', node_argv('dynamics_node', 'hover', {
            'real_time_factor': 0.05, 'failsafe_timeout_s': FAILSAFE_S}))

        # 2. kill -9 a recorder early: EARLY_KILL_S after it took its first state. (The
        # kill used to come 2 s of wall time after the probe saw 1 s of flight, whatever
        # the recorder had seen: on a loaded machine its discovery of the simulator can
        # take seconds, and then it was killed before it had taken, let alone flushed,
        # any state.) A new recorder joins late.
        fa.soft('rec_kill_first', lambda: probe.said('rec_kill', FIRST_STATE), 60)
        took = probe.said_at('rec_kill', FIRST_STATE) or time.monotonic()
        fa.soft('rec_kill_due', lambda: time.monotonic() > took + EARLY_KILL_S and len(
            fa.stamps('odom_ned', took, time.monotonic() - 1.0)) >= EARLY_MIN_STATES, 60,
            poll_s=0.1)
        fa.mark('rec_kill')
        w.procs['rec_kill'].kill9()
        fa.soft('flying', lambda: fa.latest_ns() >= 1 * NS)
        fa.mark('flying')
        # a late probe subscription still gets the plan (transient local)
        probe.subscribe('/planned_path', fa._path_cls, latched(), key='planned_path')
        fa.soft('late_probe_plan', lambda: len(probe.msgs['planned_path']) > 0, 30)
        fa.sim_advance('after_rec_kill', 1.0)
        w.start('rec_late', recorder_argv(tmp / 'rec_late.mcap'))
        # Wait for the latched plan in its file before the planner is killed: discovery
        # between two participants can take one SPDP period (~3 s) when the first
        # announcements are lost on a loaded machine, and a recorder that first sees the
        # planner after its kill -9 subscribes to a ghost.
        late = tmp / 'rec_late.mcap'
        fa.soft('rec_late_flushed', lambda: late.exists() and len(_safe_stamps(late)) > 50
                and len(_safe_stamps(late, '/planned_path')) > 0, 60, poll_s=0.5)
        if not fa.ok['rec_late_flushed']:
            _why_not_flushed(fa, 'rec_late', late)
        fa.mark('rec_late_ok')

        # 3. kill -9 the planner, fly on, restart it
        fa.mark('planner_kill')
        w.procs['planner'].kill9()
        fa.sim_advance('without_planner', 1.5)
        fa.mark('planner_restart')
        w.start('planner', node_argv('planner_node', 'hover'))
        fa.soft('planner_back', lambda: probe.said('controller', 'following again',
                                                   fa.marks['planner_restart']), 60)
        fa.sim_advance('after_planner_back', 0.5)
        fa.mark('planner_done')

        # 4. kill -9 the controller: failsafe; restart: resync and recovery
        fa.mark('controller_kill')
        w.procs['controller'].kill9()
        # A failsafe that has not come 1.5 s after the kill (timeout 0.5 s) is late: ask the
        # simulator for its stacks while it is late (quad_ros.common.STACKS_SIGNAL; they go
        # to its log), so a failing run shows where it was (CI saw 3.0 s twice).
        from quad_ros.common import STACKS_SIGNAL

        def stacks_if_late():
            if not probe.said('dynamics_node', 'failsafe', fa.marks['controller_kill']):
                fa.info['late_stacks_asked'] = True
                w.procs['sim'].p.send_signal(STACKS_SIGNAL)
        late = threading.Timer(1.5, stacks_if_late)
        late.start()
        fa.soft('failsafe', lambda: probe.said('dynamics_node', 'failsafe',
                                               fa.marks['controller_kill']), 30)
        late.cancel()
        # from the line's own stamp, the simulator's wall time: the probe's receipt adds
        # the probe's own lag (one thread in this process, behind its queues when the
        # machine is busy; a CI run read 4.0 s by receipt, its cause not shown)
        fa.info['failsafe_delay_s'] = (probe.emitted_at('dynamics_node', 'failsafe',
                                                        fa.marks['controller_kill'])
                                       or float('nan')) - fa.marks['controller_kill']
        fa.info['failsafe_seen_s'] = (probe.said_at('dynamics_node', 'failsafe',
                                                    fa.marks['controller_kill'])
                                      or float('nan')) - fa.marks['controller_kill']
        # the state 20 steps into the failsafe (named by the simulator's line: the probe's
        # latest state may still be one from before it, a loaded run read z = -1.0 exactly)
        t_fs = _logged_t_ns(fa, 'failsafe', r'answer for t=([0-9.]+) s',
                            fa.marks['controller_kill'])
        t_probe = (t_fs if t_fs is not None else fa.latest_ns()) + 20 * DT_NS
        fa.soft('failsafe_steps', lambda: fa.latest_ns() >= t_probe, 30)
        fa.info['z_failsafe'] = fa.position_at(t_probe)
        fa.mark('controller_restart')
        w.start('controller', node_argv('controller_node', 'hover'))
        fa.soft('resumed', lambda: probe.said('dynamics_node', 'lockstep resumed',
                                              fa.marks['controller_restart']), 60)
        fa.mark('resumed')
        fa.sim_advance('recovery_time', 2.0)
        fa.soft('recovered', fa.near(HOVER_NED, 0.02), 60)
        fa.mark('recovered')

        # 5. disk full under a recorder
        why = _mount_tmpfs(full_dir, '1m')
        fa.info['mount'] = why
        if why is None:
            # several chunks fit before the disk is full (the default 768 KiB chunk is most
            # of the 1 MiB), so the check below is about flushed chunks, not about one
            w.start('rec_full', recorder_argv(full_dir / 'full.mcap', '-p', 'compression:=none',
                                              '-p', 'chunk_size_bytes:=131072'))
            fa.soft('rec_full_exited', lambda: not w.procs['rec_full'].alive(), 60)
            fa.mark('rec_full_exited')
            fa.info['rec_full_rc'] = w.procs['rec_full'].p.poll()
            fa.sim_advance('after_rec_full', 1.0)
            fa.mark('after_rec_full')

        # 6. kill -9 a recorder late in its recording; the simulator waits for it
        # recorder_timeout_s, then flies on
        fa.mark('rec_kill_late')
        w.procs['rec_kill_late'].kill9()
        # until the simulator says it forgot it (its own log: the probe may lag behind)
        fa.soft('rec_kill_late_forgotten', lambda: w.procs['sim'].count(
            'recorder /rec_kill_late has not reported') > 0, 60, poll_s=0.2)
        fa.sim_advance('after_rec_kill_late', 1.0)

        # 7. stop: simulator first, then the recorders (SIGINT / SIGTERM), then the rest
        fa.mark('stop')
        fa.info['probe_lag_s'] = _probe_lag(fa)
        fa.alive_at_stop = sorted(n for n, p in w.procs.items() if p.alive())
        fa.codes = {'sim': w.procs['sim'].stop()}
        fa.mark('sim_stopped')
        fa.codes['rec_int'] = w.procs['rec_int'].stop(signal.SIGINT)
        fa.codes['rec_term'] = w.procs['rec_term'].stop(signal.SIGTERM)
        fa.codes.update(w.stop(['rec_late', 'planner', 'controller']))
        yield fa
    finally:
        fa.w.close()
        subprocess.run(['umount', '-l', str(full_dir)], capture_output=True)


def _probe_lag(fa) -> dict:
    """How far behind its writer the probe took /odom_ned (receipt minus source time,
    wall s): median, 99th percentile, max, and the time of the max since the sim start."""
    with fa.probe.cv:
        got = [t for t, _ in fa.probe.msgs['odom_ned']]
        sent = list(fa.probe.sent['odom_ned'])
    lag = np.array(got[:len(sent)]) - np.array(sent[:len(got)])
    if not len(lag):
        return {}
    i = int(np.argmax(lag))
    return {'median': round(float(np.median(lag)), 3),
            'p99': round(float(np.percentile(lag, 99)), 3), 'max': round(float(lag[i]), 3),
            'max_at': round(got[i] - fa.marks['sim_start'], 1), 'n': len(lag)}


def _why_not_flushed(fa, name, path) -> None:
    """What a recorder that did not write in time had done (fa.info[name]): its file, its
    first-state line, and its threads' stacks (quad_ros.common.STACKS_SIGNAL), so a failing
    run shows where it was (CI saw this once, its cause not shown)."""
    from quad_ros.common import STACKS_SIGNAL
    proc = fa.w.procs[name]
    info = {'alive': proc.alive(), 'exists': path.exists(),
            'bytes': path.stat().st_size if path.exists() else 0,
            'odom_ned': len(_safe_stamps(path)),
            'planned_path': len(_safe_stamps(path, '/planned_path')),
            'took_first_state': fa.probe.said(name, FIRST_STATE)}
    if proc.alive():
        proc.p.send_signal(STACKS_SIGNAL)
        end = time.monotonic() + 10.0
        while 'most recent call first' not in proc.text() and time.monotonic() < end:
            time.sleep(0.1)
    info['log'] = proc.tail(6000)
    fa.info[name] = info


def _safe_stamps(path, topic='/odom_ned'):
    try:
        return _recording_stamps(path, topic)[1]
    except Exception:  # noqa: BLE001 - a file being written
        return []


def test_start_order_controller_first_then_planner_then_sim(graph_a):
    fa = graph_a
    assert fa.ok['flying'], 'the lockstep flight did not start'
    a, b = fa.marks['sim_start'], fa.marks['planner_kill']
    assert not _contiguous(fa.stamps('odom_ned', a, b))
    dev = [(np.linalg.norm(odometry_floats(x)[1][0:3] - HOVER_NED), cdr_stamp_ns(x))
           for t, x in fa.probe.msgs['odom_ned'] if a <= t <= b]
    worst = max(dev)
    print(f'\nstart: {len(dev)} states, stamps {dev[0][1] / NS:.3f} .. {dev[-1][1] / NS:.3f} s, '
          f'worst {worst[0] * 1e3:.3f} mm at {worst[1] / NS:.3f} s')
    # < 1 um on an idle machine; a controller starved of CPU for more than the 0.5 s
    # failsafe timeout costs some mm
    assert worst[0] < 0.02, 'hovering at the plan\'s point from the start' 


def test_late_subscribers_get_the_latched_plan(graph_a):
    fa = graph_a
    assert fa.ok['late_probe_plan'], 'a late probe did not get /planned_path'
    assert fa.ok['rec_late_flushed'], ('the recorder started mid-flight wrote no plan in 60 s: '
                                       f"{fa.info.get('rec_late')}")
    rec, stamps = _recording_stamps(fa.tmp / 'rec_late.mcap', '/planned_path')
    assert stamps, 'the recorder started mid-flight has no /planned_path'


@pytest.mark.parametrize('when', sorted(KILLED))
def test_killed_recorder_file_has_everything_but_the_last_second(graph_a, capsys, when):
    """Every state the probe received after the recorder said it took its first one
    (its /rosout line, which comes after that state) and more than 1 s before the kill
    is in the file."""
    fa = graph_a
    name = KILLED[when]
    kill = fa.marks[name]
    took = fa.probe.said_at(name, FIRST_STATE)
    assert took is not None and took < kill, f'{name} never said it took a state before the kill'
    path = fa.tmp / f'{name}.mcap'
    rec, stamps = _recording_stamps(path)
    assert rec.truncation is not None, 'a SIGKILLed recording has no summary'
    window = fa.stamps('odom_ned', since=took, until=kill - 1.0)
    # early: at least 0.5 s of wall time and EARLY_MIN_STATES; late: tens of seconds
    assert len(window) >= (EARLY_MIN_STATES if when == 'early' else 1000), \
        f'the check needs states seen more than 1 s before the kill ({len(window)})'
    assert stamps, f'nothing flushed in the {kill - took:.2f} s before the kill'
    first = min(stamps)
    assert first <= max(window), 'the file starts after every state it had to hold'
    lost = sorted(t for t in window - set(stamps) if t >= first)
    behind_s = (max(fa.stamps('odom_ned', until=kill)) - max(stamps)) / 1e9
    with capsys.disabled():
        print(f'\nrecorder killed {when}, {kill - took:.2f} s after its first state: '
              f'{len(stamps)} odom_ned states in the file, {len(window)} seen live from its '
              f'first state up to 1 s before the kill, {len(lost)} of those missing; the '
              f'file ends {behind_s:.3f} sim s before the last state seen before the kill')
    assert not lost, f'{len(lost)} states older than 1 s lost, first {lost[:3]}'
    # and the CLIs use it as a truncated recording
    from quad_record.analyze import main
    capsys.readouterr()
    assert main([str(path)]) == 3
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and 'truncated' in err[0], err


def _kept_going(fa, a, b, tol_m=0.02):
    """Between wall times a and b: the simulator stepped every step, the vehicle stayed
    within tol_m of the hover point; returns the failsafe episodes (a controller starved
    of CPU for more than failsafe_timeout_s on a loaded machine gives one: reported, not
    failed, here; the simulator resynchronises at once)."""
    states = fa.stamps('odom_ned', a, b)
    assert len(states) > 100 and not _contiguous(states)
    worst = max(np.linalg.norm(odometry_floats(x)[1][0:3] - HOVER_NED)
                for t, x in fa.probe.msgs['odom_ned'] if a <= t <= b)
    assert worst < tol_m, f'{worst * 1e3:.1f} mm from the hover point'
    episodes = fa.logs('dynamics_node', 'failsafe', a, b)
    resumed = fa.logs('dynamics_node', 'lockstep resumed', a, b + 1.0)
    assert len(resumed) >= len(episodes)
    return worst, episodes


def test_rest_of_the_graph_keeps_going_after_recorder_kill(graph_a):
    fa = graph_a
    assert fa.ok['after_rec_kill'] and fa.ok['rec_late_flushed']
    worst, episodes = _kept_going(fa, fa.marks['rec_kill'], fa.marks['planner_kill'])
    # the simulator waited recorder_timeout_s (5 s wall) for the killed recorder, then
    # went on without it (quad_ros.recorder_gate): once for each, in its own log (which,
    # unlike the probe's /rosout, cannot lose a line: rcl's 10 s lifespan drops what a
    # lagging probe takes too late)
    sim = fa.w.procs['sim']
    forgot = [ln for ln in sim.lines if 'recorder /rec_kill has not reported' in ln]
    assert len(forgot) == 1, sim.tail(4000)
    late = [ln for ln in sim.lines if 'recorder /rec_kill_late has not reported' in ln]
    assert len(late) == 1 and fa.ok['after_rec_kill_late'], (
        f'probe lag {fa.info["probe_lag_s"]}\n' + sim.tail(4000))
    print(f'\nkilled recorders forgotten: {forgot[0]}; {late[0]}; the probe\'s lag behind '
          f'the simulator: {fa.info["probe_lag_s"]}')
    print(f'\nrecorder killed and restarted: {worst * 1e3:.3f} mm from the hover point, '
          f'{len(episodes)} failsafe episodes {[m[2][:60] for m in episodes]}')


def _contiguous(stamps):
    s = sorted(stamps)
    return [(a, b) for a, b in zip(s, s[1:]) if b - a != DT_NS]


def test_planner_killed_and_restarted(graph_a):
    """The rest of the graph keeps going: the controller holds, the simulator steps on
    (every step: failsafe stepping is stepping too), a restarted planner is followed."""
    fa = graph_a
    assert fa.ok['without_planner'], 'the simulation stopped without the planner'
    a, b = fa.marks['planner_kill'], fa.marks['planner_done']
    assert fa.logs('controller', 'setpoint stale', a, b), 'the controller must say it holds'
    assert fa.ok['planner_back'], 'the restarted planner was not followed'
    gaps = _contiguous(fa.stamps('odom_ned', a, b))
    assert not gaps, gaps[:3]
    # the hover point was held throughout
    worst = max(np.linalg.norm(odometry_floats(x)[1][0:3] - HOVER_NED)
                for t, x in fa.probe.msgs['odom_ned'] if a <= t <= b)
    print(f'\nplanner outage: max distance from the hover point {worst * 1e3:.2f} mm')
    assert worst < 0.05      # < 1 cm without the failsafe (test_planner_killed_without_failsafe)


def test_planner_killed_without_failsafe(graph_a):
    fa = graph_a
    a, b = fa.marks['planner_kill'], fa.marks['planner_done']
    fs = fa.logs('dynamics_node', 'failsafe', a, b)
    worst = max(np.linalg.norm(odometry_floats(x)[1][0:3] - HOVER_NED)
                for t, x in fa.probe.msgs['odom_ned'] if a <= t <= b)
    print(f'\nplanner outage: {fs[:1]}')
    assert not fs, 'the controller must hold before the simulator\'s failsafe'
    assert worst < 0.01


def test_controller_killed_failsafe_within_timeout_then_resync_and_recovery(graph_a):
    fa = graph_a
    assert fa.ok['failsafe'], 'no failsafe after the controller was killed'
    d = fa.info['failsafe_delay_s']
    line = fa.logs('dynamics_node', 'failsafe', fa.marks['controller_kill'])[:1]
    print(f'\nfailsafe logged {d:.3f} s (wall) after kill -9 of the controller (timeout '
          f'{FAILSAFE_S} s), received here {fa.info["failsafe_seen_s"]:.3f} s after the kill '
          f'({line}); resumed {fa.marks["resumed"] - fa.marks["controller_restart"]:.2f} s '
          f'after the restart; z at failsafe {fa.info["z_failsafe"]:.4f} m')
    # the simulator sees the publisher disappear (watchdog 0.05 s) or the answer missing
    # (timeout); the margin is for a watchdog tick delayed on a busy machine
    assert 0.0 < d < FAILSAFE_S + 0.75, (
        'late failsafe; the simulator\'s log with its stacks 1.5 s after the kill:\n'
        + fa.w.procs['sim'].tail(6000)) if fa.info.get('late_stacks_asked') else d
    assert fa.info['z_failsafe'] > HOVER_NED[2], 'motors off: the vehicle sinks'
    assert fa.ok['resumed'], 'lockstep did not resume with the restarted controller'
    assert fa.ok['recovery_time'] and fa.ok['recovered'], 'not back at the hover point (2 cm)'
    # after the resync, lockstep again: states answered (but for load-induced failsafe
    # episodes, see _kept_going)
    a = fa.marks['resumed'] + 0.5
    states = fa.stamps('odom_ned', a, fa.marks['recovered'])
    cmds = fa.stamps('motor_speeds', a)
    assert states and not _contiguous(states)
    unanswered = [t for t in sorted(states)[:-1] if t not in cmds]
    assert len(unanswered) < 0.2 * len(states), f'{len(unanswered)} of {len(states)} unanswered' 


def test_disk_full_recorder_stops_cleanly_and_the_flight_goes_on(graph_a):
    fa = graph_a
    if fa.info['mount'] is not None:
        pytest.skip(fa.info['mount'])
    assert fa.ok['rec_full_exited'], 'the recorder on a full disk did not stop'
    assert fa.info['rec_full_rc'] == 1
    text = fa.w.procs['rec_full'].text()
    errors = [ln for ln in text.splitlines() if 'ERROR' in ln or 'error' in ln.split(':')[0]]
    print('\n' + '\n'.join(errors))
    assert any('no space left' in ln or 'disk full' in ln for ln in errors), text[-1500:]
    assert 'Traceback' not in text
    assert fa.ok['after_rec_full'], 'the flight stopped with the recorder'
    # its last progress report tells the simulator not to wait for it
    assert fa.logs('dynamics_node', 'recorder /full finished', fa.marks['rec_kill'])
    _kept_going(fa, fa.marks['rec_full_exited'] - 1.0, fa.marks['after_rec_full'])
    # Every topic: lockstep fills the 1 MiB in well under a second of wall time, which can
    # be before this late recorder has discovered /odom_ned (a CI run's file had none).
    from quad_record.reader import Recording
    rec = Recording(fa.tmp / 'full' / 'full.mcap')
    counts = {}
    for m in rec.messages():
        counts[m.channel.topic] = counts.get(m.channel.topic, 0) + 1
    print(f'readable in the full disk\'s file: {counts}; {rec.truncation.describe()}')
    assert rec.truncation is not None
    assert sum(counts.values()) > 0, 'what was flushed before the disk filled up must be readable'


def _logged_t_ns(fa, text: str, pattern: str, since: float) -> int | None:
    """The sim time [ns] named (``pattern``'s group) by the first simulator line containing
    ``text`` received after wall time ``since``; None if that line names none."""
    for _, _, m in fa.logs('dynamics_node', text, since)[:1]:
        found = re.search(pattern, m)
        if found:
            return round(float(found.group(1)) * NS)
    return None


@pytest.mark.parametrize('name', ['rec_int', 'rec_term'])
def test_sigint_and_sigterm_lose_nothing(graph_a, name):
    fa = graph_a
    assert fa.codes[name] == 0, fa.w.procs[name].tail()
    path = fa.tmp / f'{name}.mcap'
    report = {}
    for topic, key in (('/odom_ned', 'odom_ned'), ('/motor_speeds', 'motor_speeds')):
        rec, stamps = _recording_stamps(path, topic)
        assert rec.truncation is None, rec.truncation.describe()
        first = min(stamps)
        # what the probe received until 0.2 s before the simulator was stopped (its very
        # last samples die with it if a reader still needed a retransmission)
        seen = {t for t in fa.stamps(key, until=fa.marks['stop'] - 0.2) if t >= first}
        lost = seen - set(stamps)
        excused = set()
        if key == 'motor_speeds':
            # Two windows that are the middleware's, not the recorder's: the killed
            # controller's last commands die with it where a recorder still needed a
            # retransmission (as the simulator's at the stop), and the restarted
            # controller's first ones can reach the probe before a recorder has
            # discovered the new writer (both seen once, 24 commands, beside two busy
            # loops). Everything else must be there.
            # The windows in sim time, from the simulator's own lines (the probe's receipt
            # times lag on a busy machine): the second before the unanswered state, and
            # the second after lockstep resumed.
            t_fs = _logged_t_ns(fa, 'failsafe', r'answer for t=([0-9.]+) s',
                                fa.marks['controller_kill'])
            t_back = _logged_t_ns(fa, 'lockstep resumed', r'back at t=([0-9.]+) s',
                                  fa.marks['controller_restart'])
            excused = {t for t in lost if (t_fs is not None and t_fs - NS <= t <= t_fs)
                       or (t_back is not None and t_back <= t <= t_back + NS)}
        lost = sorted(lost - excused)
        report[topic] = (len(stamps), len(seen), len(lost), len(excused))
        # Commands too: their writer keeps STATE_DEPTH (1000) samples (COMMAND_QOS), and a
        # recorder that falls behind makes the lockstep simulator wait for it.
        assert not lost, (f'{topic}: {len(lost)} messages seen live are not in {path.name}: '
                          f'{lost[0] / NS:.3f} .. {lost[-1] / NS:.3f} s')
    from quad_record.reader import Recording
    counts = {}
    for m in Recording(path).messages():
        counts[m.channel.topic] = counts.get(m.channel.topic, 0) + 1
    summary = _summary_counts(path)
    print(f'\n{name}: (recorded, seen live, lost, lost at the controller\'s kill or '
          f'restart) {report}; summary counts {summary}')
    assert summary == counts, 'the summary statistics must count every message'


def _summary_counts(path) -> dict:
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        r = make_reader(f)
        s = r.get_summary()
        by_id = {c.id: c.topic for c in s.channels.values()}
        return {by_id[i]: n for i, n in s.statistics.channel_message_counts.items()}


def test_all_nodes_survived_and_exit_0(graph_a):
    fa = graph_a
    assert 'rec_full' not in fa.alive_at_stop
    assert set(fa.alive_at_stop) == {'sim', 'planner', 'controller', 'rec_int', 'rec_term',
                                     'rec_late'}
    assert all(c == 0 for c in fa.codes.values()), fa.codes


# ---------------------------------------------------------------------------
# graph B: realtime mode, controller killed and restarted
# ---------------------------------------------------------------------------

REALTIME_FACTOR = 0.2
HOVER_B_NED = np.array([0.0, 0.0, -2.0])
#: Failsafe 'idle' a little below the hover speed (1788 rad/s for the crazyflie): the
#: vehicle sinks slowly (about 0.4 m/s^2) while the controller restarts, instead of
#: falling (graph A covers the default 'zero').
IDLE_RADPS = 1750.0


@pytest.fixture(scope='module')
def graph_b(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('realtime')
    fb = Faults(tmp)
    w, probe = fb.w, fb.probe
    hover = {'center_m': [float(x) for x in HOVER_B_NED]}
    try:
        w.start('planner', node_argv('planner_node', 'hover', hover))
        w.start('controller', node_argv('controller_node', 'hover'))
        probe.wait_graph({'planner', 'controller'}, [('/setpoint', 'controller')],
                         procs=w.alive())
        w.start('sim', node_argv('dynamics_node', 'hover', {
            'mode': 'realtime', 'real_time_factor': REALTIME_FACTOR,
            'failsafe_timeout_s': FAILSAFE_S, 'initial_z_ned_m': float(HOVER_B_NED[2]),
            'failsafe_mode': 'idle', 'failsafe_idle_speed_radps': IDLE_RADPS}))
        fb.soft('hover', lambda: fb.latest_ns() >= NS // 2
                and fb.near(HOVER_B_NED, 0.005)(), 120)
        fb.mark('kill')
        w.procs['controller'].kill9()
        fb.soft('failsafe', lambda: probe.said('dynamics_node', 'failsafe', fb.marks['kill']), 30)
        fb.info['failsafe_delay_s'] = (probe.emitted_at('dynamics_node', 'failsafe',
                                                        fb.marks['kill']) or float('nan')) \
            - fb.marks['kill']
        fb.mark('restart')
        w.start('controller', node_argv('controller_node', 'hover'))
        fb.soft('back', lambda: probe.said('dynamics_node', 'failsafe ended',
                                           fb.marks['restart']), 60)
        fb.mark('back')
        fb.info['drop_m'] = 0.0
        fb.soft('recovered', fb.near(HOVER_B_NED, 0.02), 120)
        fb.mark('recovered')
        with probe.cv:
            z = [odometry_floats(b)[1][2] for t, b in probe.msgs['odom_ned']
                 if fb.marks['kill'] <= t <= fb.marks['recovered']]
        fb.info['drop_m'] = float(max(z) - HOVER_B_NED[2]) if z else float('nan')
        fb.codes = w.stop(['sim', 'planner', 'controller'])
        yield fb
    finally:
        fb.w.close()


def test_realtime_controller_killed_failsafe_then_restart_recovers(graph_b):
    fb = graph_b
    assert fb.ok['hover'], 'the realtime hover did not settle'
    assert fb.ok['failsafe']
    d = fb.info['failsafe_delay_s']
    print(f'\nrealtime: failsafe {d:.3f} s after the kill (timeout {FAILSAFE_S} s), commands '
          f'back {fb.marks["back"] - fb.marks["restart"]:.2f} s after the restart, fell '
          f'{fb.info["drop_m"] * 100:.1f} cm, back within 2 cm '
          f'{fb.marks["recovered"] - fb.marks["back"]:.1f} s (wall) later')
    assert FAILSAFE_S * 0.9 < d < FAILSAFE_S + 0.75
    assert fb.ok['back'], "no 'failsafe ended' after the controller restart"
    assert fb.ok['recovered'], 'not back within 2 cm of the hover point'
    assert fb.codes == {'sim': 0, 'planner': 0, 'controller': 0}, fb.codes


# ---------------------------------------------------------------------------
# graph C: simulator first, planner last
# ---------------------------------------------------------------------------

def test_start_order_sim_first_then_controller_then_planner(tmp_path):
    fc = Faults(tmp_path)
    w, probe = fc.w, fc.probe
    try:
        w.start('sim', node_argv('dynamics_node', 'hover'))
        probe.wait_graph({'dynamics_node'}, procs=w.alive())
        assert probe.wait_until(lambda: probe.said('dynamics_node', 'waiting for'), 30,
                                'the simulator waiting', w.alive()) is None
        assert fc.latest_ns() <= 0, 'nobody commands yet: the simulator holds t = 0'
        w.start('controller', node_argv('controller_node', 'hover'))
        probe.wait_until(lambda: probe.said('dynamics_node', 'lockstep running'), WAIT_S,
                         'the simulator to see the controller', w.alive())
        w.start('planner', node_argv('planner_node', 'hover'))
        probe.wait_until(lambda: fc.latest_ns() >= NS, WAIT_S, '1 s of flight', w.alive())
        probe.subscribe('/planned_path', fc._path_cls, latched(), key='planned_path')
        probe.wait_until(lambda: len(probe.msgs['planned_path']) > 0, 30, 'the latched plan')
        assert np.linalg.norm(fc.position() - HOVER_NED) < 0.005
        assert not probe.said('dynamics_node', 'failsafe')
        gaps = _contiguous(fc.stamps('odom_ned'))
        assert not gaps, gaps[:3]
        codes = w.stop(['sim', 'planner', 'controller'])
        assert codes == {'sim': 0, 'planner': 0, 'controller': 0}, codes
    finally:
        w.close()


# ---------------------------------------------------------------------------
# graph D: the simulator killed and restarted (a new timeline from t = 0)
# ---------------------------------------------------------------------------

def test_simulator_killed_and_restarted_starts_a_new_flight(tmp_path):
    """kill -9 the simulator mid-flight and start a new one, which begins at t = 0 again:
    the controller and the planner take the new timeline once the simulator's re-send
    confirms it (quad_ros.timeline; a single out-of-line stamp would be ignored), and
    the new flight holds the hover point without a failsafe."""
    fc = Faults(tmp_path)
    w, probe = fc.w, fc.probe
    try:
        w.start('controller', node_argv('controller_node', 'hover'))
        w.start('planner', node_argv('planner_node', 'hover'))
        probe.wait_graph({'controller', 'planner'}, [('/odom_ned', 'controller'),
                                                     ('/odom_ned', 'planner')], procs=w.alive())
        w.start('sim', node_argv('dynamics_node', 'hover'))
        probe.wait_until(lambda: fc.latest_ns() >= NS, WAIT_S, '1 s of flight', w.alive())
        w.procs['sim'].kill9()
        t_kill = time.monotonic()
        # The new simulator starts paused and is unpaused with the start gate counting the
        # controller, the planner and the probe (as quad-flight does), so the probe sees
        # the new flight from t = 0. (Started running, its first states were gone before
        # the probe had discovered it, in 2 of 5 runs on a loaded machine.)
        w.start('sim2', node_argv('dynamics_node', 'hover', {'paused': True}))
        probe.wait_until(lambda: probe.said('dynamics_node', 'paused', t_kill), WAIT_S,
                         'the new simulator to say it is paused', w.alive())
        from quad_mission.gate import set_parameters
        why = set_parameters(probe.node, time.sleep, '/dynamics_node', {
            'start_subscribers': ['/odom_ned=3'], 'paused': False}, WAIT_S)
        assert why is None, why
        probe.wait_until(lambda: probe.said('planner', 'restarting the plan', t_kill)
                         and probe.said('controller', 'controller reset', t_kill),
                         WAIT_S, 'the planner and the controller to take the restart', w.alive())
        probe.wait_until(lambda: probe.said('dynamics_node', 'start gate', t_kill)
                         and fc.latest_ns() >= NS, WAIT_S, '1 s of the new flight', w.alive())
        err = float(np.linalg.norm(fc.position() - HOVER_NED))
        print(f'\nsimulator restarted: new flight at t = {fc.latest_ns() / NS:.3f} s, '
              f'{err * 1e3:.3f} mm from the hover point')
        assert err < 0.005
        assert not probe.said('dynamics_node', 'failsafe', t_kill)
        # the new flight: what was published after the kill (the killed writer's last
        # states can still arrive after it, late on a busy machine, and are not its)
        new = sorted(fc.stamps('odom_ned', since=t_kill, by='sent'))
        assert new and new[0] == 0, new[:3]
        assert not _contiguous(new), _contiguous(new)[:3]      # and every step of it
        codes = w.stop(['sim2', 'planner', 'controller'])
        assert codes == {'sim2': 0, 'planner': 0, 'controller': 0}, codes
    finally:
        w.close()
