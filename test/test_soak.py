"""Issue 9, long runs: a soak flight of one simulated hour in lockstep (marked ``slow``).

The graph: dynamics_node, planner_node (the circle scenario, endless), controller_node and
a recorder of every topic, as subprocesses; this process only follows /clock (to know
when to stop) and samples each process's VmRSS (/proc/<pid>/status) and CPU time.

Checks, from the recording (a separate process with deep queues):
* no missed step: the odom_ned stamps are every control period from the first to the
  last, the same stamps are on /clock; every state but the last has its answer on
  /motor_speeds in the recording;
* no growing latency: the wall time per lockstep step (the recorded publish times of
  consecutive states, i.e. the simulator's own clock; 10th percentile, robust to other
  load on the machine) and the CPU time per simulated second in the last window are at
  most 1.5 x the first window's (windows: 5 simulated minutes, or a quarter of a shorter
  run);
* memory: every process's RSS grows by less than 20 MB between the end of the first
  window and the end;
* |q| of every recorded state within 1e-12 of 1;
* the recording is complete: its summary counts are the messages it holds, and it holds
  one state per step.

Mode: QUAD_SOAK_MODE=processes (default: a process per node, as quad-flight starts
them) or composed (the same nodes and arguments in one process on one executor, as
``quad-flight --composed``; several times faster than real time).

Length: QUAD_SOAK_SIM_S (default 3600 simulated seconds). Measured on 2 cores: 300 s
in 354 s of wall time (0.85 x real time, machine lightly loaded; 0.45 x with a load
average of 7) and 83 MB of recording per 300 s: the hour takes about 70 min of wall time
(up to ~2.2 h on a busy machine), writes about 1 GB and takes a few minutes to read back.
Deselected unless selected (setup.cfg addopts = -m "not slow"):
``pytest -m slow test/test_soak.py``.
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
import pytest

from helpers_ros import (NS, World, best_effort, cdr_stamp_ns, exe, node_argv,
                         odometry_floats)

pytestmark = pytest.mark.slow

SIM_S = float(os.environ.get('QUAD_SOAK_SIM_S', '3600'))
#: 'processes' (one per node, as quad-flight starts them) or 'composed' (one process)
MODE = os.environ.get('QUAD_SOAK_MODE', 'processes')
WINDOW_S = min(300.0, SIM_S / 4)
SAMPLE_S = min(30.0, WINDOW_S / 5)       # RSS / CPU sampling period [sim s]
DT_NS = 2_000_000
RSS_GROWTH_KB = 20 * 1024
LATENCY_GROWTH = 1.5
QUAT_TOL = 1e-12
FAILSAFE_S = 30.0      # simulator watchdog [wall s]


def _selected(config) -> bool:
    expr = config.getoption('markexpr') or ''
    return 'slow' in expr and 'not slow' not in expr


@pytest.fixture(scope='module')
def soak(tmp_path_factory, request):
    # setup.cfg deselects 'slow' by default; this guards a run that names the file
    # without -m slow (a module fixture starts before any function-scoped skip).
    if not _selected(request.config):
        pytest.skip('soak flight: run with  pytest -m slow test/test_soak.py')
    from rosgraph_msgs.msg import Clock
    tmp = tmp_path_factory.mktemp('soak')
    w = World(tmp)
    probe = w.probe
    mcap = tmp / 'soak.mcap'
    last = {'ns': -1}

    def on_clock(m):
        last['ns'] = m.clock.sec * NS + m.clock.nanosec
    probe.node.create_subscription(Clock, '/clock', on_clock, best_effort(1))
    rec_args = ['--ros-args', '-p', f'output:={mcap}', '-p', 'discovery_period_s:=0.1']
    # The wall-clock watchdog is the failsafe tests' business: here a stall of the
    # machine (other load) must not turn lockstep into real-time stepping.
    sim_argv = node_argv('dynamics_node', 'circle', {'failsafe_timeout_s': FAILSAFE_S})
    planner_argv = node_argv('planner_node', 'circle', {'duration_s': 0.0})
    controller_argv = node_argv('controller_node', 'circle')
    try:
        if MODE == 'composed':
            # the same nodes with the same arguments on one executor (quad-flight
            # --composed); the simulator starts paused and is released by the process
            # once the graph is complete
            roles = [{'role': 'recorder', 'args': rec_args},
                     {'role': 'planner', 'args': planner_argv[1:]},
                     {'role': 'controller', 'args': controller_argv[1:]},
                     {'role': 'sim', 'args': sim_argv[1:]}]
            w.start('stack', [sys.executable, '-m', 'quad_mission.composed', json.dumps(roles)])
        else:
            w.start('recorder', exe('recorder') + rec_args)
            w.start('planner', planner_argv)
            w.start('controller', controller_argv)
            probe.wait_graph({'planner', 'controller', 'recorder'},
                             [('/setpoint', 'controller'), ('/setpoint', 'recorder')],
                             procs=w.alive())
            w.start('sim', sim_argv)
        procs = list(w.procs.values())
        samples = []          # (sim s, wall s, {name: (rss kB, cpu s)})
        t_wall0 = time.monotonic()
        next_sample = 0.0
        while last['ns'] < SIM_S * NS:
            dead = [p for p in procs if not p.alive()]
            assert not dead, f'{dead[0].name} exited:\n{dead[0].tail()}'
            t = last['ns'] / NS
            if t >= next_sample:
                samples.append((t, time.monotonic() - t_wall0,
                                {p.name: (p.rss_kb(), p.cpu_s()) for p in procs}))
                next_sample += SAMPLE_S
            time.sleep(0.2)
        samples.append((last['ns'] / NS, time.monotonic() - t_wall0,
                        {p.name: (p.rss_kb(), p.cpu_s()) for p in procs}))
        wall = time.monotonic() - t_wall0
        # the simulator first: the others see its last state, the recorder records all
        codes = w.stop(['stack'] if MODE == 'composed'
                       else ['sim', 'planner', 'controller', 'recorder'])
        yield {'mcap': mcap, 'samples': samples, 'wall_s': wall, 'codes': codes, 'world': w}
    finally:
        w.close()


@pytest.fixture(scope='module')
def recorded(soak):
    """Per topic: stamps (header or clock) and publish times, read once."""
    from quad_record.reader import Recording
    rec = Recording(soak['mcap'])
    out = {'/odom_ned': ([], [], []), '/clock': ([], [], []), '/motor_speeds': ([], [], [])}
    counts = {}
    worst_q = 0.0
    for m in rec.messages():
        topic = m.channel.topic
        counts[topic] = counts.get(topic, 0) + 1
        if topic not in out:
            continue
        stamps, pub, _ = out[topic]
        stamps.append(cdr_stamp_ns(m.data))
        pub.append(m.publish_time_ns)
        if topic == '/odom_ned':
            q = odometry_floats(m.data)[1][3:7]
            worst_q = max(worst_q, abs(float(np.sqrt(q @ q)) - 1.0))
    return {'rec': rec, 'counts': counts, 'topics': out, 'worst_q': worst_q}


def test_soak_ran_and_exited_cleanly(soak):
    s = soak
    t_end = s['samples'][-1][0]
    print(f'\nsoak: {t_end:.0f} sim s in {s["wall_s"]:.0f} s wall '
          f'({t_end / s["wall_s"]:.2f} x real time)')
    assert t_end >= SIM_S
    assert s['codes'] == {n: 0 for n in s['codes']} and len(s['codes']) == (
        1 if MODE == 'composed' else 4), s['codes']


def test_no_missed_step(recorded):
    odom = np.unique(recorded['topics']['/odom_ned'][0])
    assert odom[-1] >= SIM_S * NS
    d = np.diff(odom)
    assert np.all(d == DT_NS), f'{int(np.sum(d != DT_NS))} gaps, first at ' \
        f'{odom[1:][d != DT_NS][:3]}'
    # one /clock per state (on the span both were recorded: the recorder subscribes to
    # each topic when it discovers it)
    clock = np.unique(recorded['topics']['/clock'][0])
    lo, hi = max(clock[0], odom[0]), min(clock[-1], odom[-1])
    assert np.array_equal(clock[(clock >= lo) & (clock <= hi)], odom[(odom >= lo) & (odom <= hi)])
    assert hi - lo >= (odom[-1] - odom[0]) - NS


def test_every_command_recorded(recorded):
    """Every state but the last was answered (lockstep) and the recorder has the answer."""
    odom = np.unique(recorded['topics']['/odom_ned'][0])
    cmds = set(recorded['topics']['/motor_speeds'][0])
    missing = [int(t) for t in odom[:-1] if t not in cmds]
    runs = sum(1 for a, b in zip([None] + missing, missing) if a is None or b - a != DT_NS)
    assert not missing, f'{len(missing)} commands not recorded ({runs} runs), first ' \
        f'{missing[:3]}'


def _cpu_per_sim_s(samples, t0, t1):
    """CPU seconds (all processes) per simulated second between the samples
    nearest to sim times t0 and t1."""
    a = min(samples, key=lambda x: abs(x[0] - t0))
    b = min(samples, key=lambda x: abs(x[0] - t1))
    cpu = sum(b[2][n][1] - a[2][n][1] for n in b[2])
    return cpu / max(b[0] - a[0], 1e-9)


def test_no_growing_latency(soak, recorded):
    """Per-step wall time (the recorded publish times of consecutive states, i.e. the
    simulator's clock) and CPU per simulated second, first window vs last. The machine
    is shared, so the wall-time check uses the 10th percentile (the cycles nobody else
    delayed: a latency that grows with the run, e.g. an ever longer list, raises those
    too) and CPU time; medians and the 99th percentile are printed."""
    stamps, pub, _ = recorded['topics']['/odom_ned']
    first = {}
    for t, p in zip(stamps, pub):
        first.setdefault(t, p)          # a re-sent state keeps its first publication
    t = np.array(sorted(first))
    p = np.array([first[x] for x in t], dtype=np.int64)
    cyc = np.diff(p) / 1e6              # wall ms per step
    ts = t[1:] / NS
    w0 = cyc[(ts >= ts[0]) & (ts < ts[0] + WINDOW_S)]
    w1 = cyc[ts > ts[-1] - WINDOW_S]
    q0, q1 = (np.percentile(w, [10, 50, 99]) for w in (w0, w1))
    end = soak['samples'][-1][0]
    c0 = _cpu_per_sim_s(soak['samples'], 0.0, WINDOW_S)
    c1 = _cpu_per_sim_s(soak['samples'], end - WINDOW_S, end)
    print(f'\ncycle time [ms] p10 / median / p99: first {WINDOW_S:.0f} s '
          f'{q0[0]:.3f} / {q0[1]:.3f} / {q0[2]:.2f}, last {q1[0]:.3f} / {q1[1]:.3f} / '
          f'{q1[2]:.2f}; CPU per sim second {c0:.2f} -> {c1:.2f}')
    assert q1[0] <= LATENCY_GROWTH * q0[0]
    assert c1 <= LATENCY_GROWTH * c0


def test_memory_growth_under_20_mb(soak):
    samples = soak['samples']
    base = next(s for s in samples if s[0] >= WINDOW_S)
    end = samples[-1]
    growth = {n: end[2][n][0] - base[2][n][0] for n in end[2]}
    print('\nRSS growth [kB] from the end of the first window to the end: '
          + ', '.join(f'{n} {g} (now {end[2][n][0]})' for n, g in growth.items())
          + '; CPU s: ' + ', '.join(f'{n} {end[2][n][1]:.0f}' for n in end[2]))
    assert all(g < RSS_GROWTH_KB for g in growth.values()), growth


def test_quaternion_norm(recorded):
    print(f'\nmax | |q| - 1 | over the flight: {recorded["worst_q"]:.3e}')
    assert recorded['worst_q'] <= QUAT_TOL


def test_recording_complete(soak, recorded):
    from mcap.reader import make_reader
    with open(soak['mcap'], 'rb') as f:
        s = make_reader(f).get_summary()
        by_id = {c.id: c.topic for c in s.channels.values()}
        summary = {by_id[i]: n for i, n in s.statistics.channel_message_counts.items()}
    assert recorded['rec'].truncation is None
    assert summary == recorded['counts']
    n_states = len(np.unique(recorded['topics']['/odom_ned'][0]))
    assert recorded['counts']['/clock'] >= n_states - 1
    size_mb = soak['mcap'].stat().st_size / 1e6
    print(f'\nrecording: {sum(summary.values())} messages, {size_mb:.0f} MB')
