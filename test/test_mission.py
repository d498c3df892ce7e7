"""quad-flight end to end (the console script as a subprocess, real node processes), its
user-mistake handling, Ctrl-C, the composed mode and two vehicles.

Oracles: the recording is read back with the independent mcap_ros2 reader (not the
project's own reader), figures are checked as PNG files, exit statuses and the exact
number of error lines are checked. The default scenario's run (module fixture) is shared by
several tests; its wall time is printed, not asserted (bench/bench_mission.py measures it
against quad-flight's start-up floor).
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import next_domain_id
from quad_mission import cli
from quad_mission.scenarios import DEFAULT_SCENARIO, load_scenario

BIN = Path(sys.executable).parent
QUAD_FLIGHT = str(BIN / 'quad-flight')


def env_for_test() -> dict:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(next_domain_id())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def run_cli(args, cwd, timeout=240, env=None):
    t0 = time.monotonic()
    p = subprocess.run([QUAD_FLIGHT, *args], cwd=cwd, env=env or env_for_test(),
                       capture_output=True, text=True, timeout=timeout)
    return p, time.monotonic() - t0


def independent_odom_stamps(mcap: Path, topic='/odom_ned') -> list[int]:
    from mcap_ros2.reader import read_ros2_messages
    return [m.ros_msg.header.stamp.sec * 10 ** 9 + m.ros_msg.header.stamp.nanosec
            for m in read_ros2_messages(str(mcap), topics=[topic])]


def is_png(p: Path) -> bool:
    return p.is_file() and p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


# ---------------------------------------------------------------------------
# the default scenario
# ---------------------------------------------------------------------------

@pytest.fixture(scope='module')
def default_run(tmp_path_factory):
    cwd = tmp_path_factory.mktemp('default')
    p, wall = run_cli(['--name', 'default'], cwd)
    print(f'\nquad-flight (default scenario {DEFAULT_SCENARIO}): {wall:.1f} s wall, '
          f'exit {p.returncode}')
    return p, wall, cwd


def test_default_scenario_flies_records_and_analyses(default_run):
    p, _, cwd = default_run
    assert p.returncode == 0, p.stderr[-3000:]
    mcap = cwd / 'runs' / 'default.mcap'
    assert mcap.is_file()
    stamps = independent_odom_stamps(mcap)
    duration_ns = int(load_scenario(DEFAULT_SCENARIO).duration_s * 1e9)
    # Lockstep: every state once (a re-sent state twice), from t=0 (the simulator starts
    # paused and is unpaused once the recorder is subscribed: the start gate) to exactly the
    # duration (the simulator's max_sim_time_s), none missing in between (the writer history,
    # quad_ros.qos STATE_QOS, is 2 s of states deep).
    s = sorted(set(stamps))
    every = list(range(0, duration_ns + 1, 2_000_000))
    print(f'\nrecorded states {s[0] / 1e9:.3f} .. {s[-1] / 1e9:.3f} s of sim time, '
          f'{len(set(every) - set(s))} missing')
    assert s == every, (s[:3], s[-3:], len(s), len(every))
    assert len(stamps) - len(s) <= 5          # a few re-sent states (same stamp twice)
    out = p.stdout
    assert 'tracking' in out and 'position error [m]' in out and 'motors:' in out
    # take-off from the ground and landing: the analysis sees both
    m = re.search(r'ground: started on ground (\w+), touchdowns (\d+), crashes (\d+)', out)
    assert m and int(m.group(2)) >= 1 and m.group(3) == '0', out
    assert m.group(1) == 'True', out          # the take-off is in the recording
    rms = float(re.search(r'position error \[m\].*RMS norm ([0-9.e+-]+)', out).group(1))
    print(f'default scenario tracking RMS {rms:.3g} m')
    assert rms < 0.01
    assert 'Traceback' not in p.stderr
    # (its wall time, printed above, is a benchmark: bench/bench_mission.py)


def test_default_recording_carries_its_scenario_file(default_run):
    """Issue 17: quad-flight attaches the scenario file it flew to the recording, byte for
    byte, beside every node's parameter record."""
    from quad_record.provenance import read_provenance
    p, _, cwd = default_run
    assert p.returncode == 0, p.stderr[-3000:]
    prov = read_provenance(cwd / 'runs' / 'default.mcap')
    sc = load_scenario(DEFAULT_SCENARIO)
    assert [(a.name, a.data) for a in prov.attachments] == [(sc.path.name, sc.path.read_bytes())]
    assert set(prov.nodes) == {'/dynamics_node', '/planner', '/controller', '/recorder'}


def test_rerun_flies_the_recorded_flight_again_byte_for_byte(default_run):
    """Issue 17: ``quad-flight --rerun`` takes the scenario, vehicle, duration and every
    node's start-up parameters from a recording; on unchanged code the re-flight's
    odometry is byte-identical to the original, and analyze --compare says the start-up
    parameters are the same. With --set controller.kp_pos the flight differs and the
    compare names the changed gain. The recording being flown again is never replaced."""
    import subprocess
    import sys

    from quad_record.reader import Recording
    p, _, cwd = default_run
    assert p.returncode == 0, p.stderr[-3000:]
    src = cwd / 'runs' / 'default.mcap'

    def odometry(path):
        return [bytes(m.data) for m in Recording(path).messages({'/odom_ned'})]
    r, wall = run_cli(['--rerun', str(src), '--name', 'again', '--no-figures'], cwd)
    assert r.returncode == 0, r.stderr[-3000:]
    again = cwd / 'runs' / 'again.mcap'
    a, b = odometry(src), odometry(again)
    print(f'\nre-flight of {src.name}: {len(b)} odom_ned messages, byte-identical: {a == b} '
          f'({wall:.1f} s wall)')
    assert len(a) > 1000 and a == b

    def compare(x, y):
        c = subprocess.run([sys.executable, '-m', 'quad_record.analyze', str(x), '--compare',
                            str(y)], capture_output=True, text=True, timeout=300)
        assert c.returncode == 0, c.stderr
        return c.stdout
    same = compare(src, again)
    assert 'parameters: the same start-up values in A and B' in same, same[-1500:]
    r, _ = run_cli(['--rerun', str(src), '--name', 'gain', '--no-figures',
                    '--set', 'controller.kp_pos=[40.0, 40.0, 48.0]'], cwd)
    assert r.returncode == 0, r.stderr[-3000:]
    gain = cwd / 'runs' / 'gain.mcap'
    assert odometry(gain) != a
    diff = compare(src, gain)
    print(diff[-600:])
    assert 'parameters that differ' in diff and '/controller kp_pos: A [48.0, 48.0, 48.0]  B ' \
        '[40.0, 40.0, 48.0]' in diff, diff[-1500:]
    r, _ = run_cli(['--rerun', str(src), '--name', 'default', '--overwrite'], cwd)
    assert r.returncode == 2 and 'would replace the one flown again' in r.stderr
    assert odometry(src) == a


def test_default_scenario_writes_figures_and_logs(default_run):
    _, _, cwd = default_run
    d = cwd / 'runs' / 'default'
    for f in ('path3d.png', 'errors.png', 'motors.png'):
        assert is_png(d / f), f
    assert (d / 'index.html').read_text().startswith('<')
    logs = sorted(f.name for f in (d / 'logs').iterdir())
    assert logs == ['controller.log', 'dynamics_node.log', 'planner.log', 'recorder.log']


def test_existing_recording_is_never_overwritten(default_run, capsys):
    _, _, cwd = default_run
    mcap = cwd / 'runs' / 'default.mcap'
    before = mcap.stat().st_mtime_ns, mcap.stat().st_size
    old = os.getcwd()
    os.chdir(cwd)
    try:
        rc = cli.main(['--name', 'default'])
    finally:
        os.chdir(old)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'exists' in err[0] and '--overwrite' in err[0]
    assert (mcap.stat().st_mtime_ns, mcap.stat().st_size) == before


# ---------------------------------------------------------------------------
# user mistakes: one line, exit 2, no traceback, nothing started
# ---------------------------------------------------------------------------

def test_unknown_scenario_subprocess(tmp_path):
    p, _ = run_cli(['--scenario', 'loop-the-loop'], tmp_path, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert "unknown scenario 'loop-the-loop'" in lines[0] and 'figure8' in lines[0]
    assert not (tmp_path / 'runs').exists()


@pytest.mark.parametrize('args,needle', [
    (['--vehicle', 'BADFILE'], 'not valid YAML'),
    (['--vehicle', 'no_such_vehicle'], 'no such vehicle'),
    (['--duration', '-1'], '--duration'),
    (['--duration', 'nan'], '--duration'),
    (['--vehicles', '0'], '--vehicles'),
    (['--namespace', '1bad'], '--namespace'),
    (['--set', 'planner=3'], '--set'),
    (['--set', 'nosuchnode.x=3'], '--set'),
    (['--scenario', 'BADSCENARIO'], 'ros__parameters'),
    (['--scenario', 'missing.yaml'], 'no such scenario file'),
    (['--rerun', 'missing.mcap'], 'no such file'),
    (['--rerun', 'missing.mcap', '--scenario', 'circle'], 'takes the scenario and vehicle'),
    (['--rerun', 'BADSCENARIO'], 'not an MCAP file'),
])
def test_user_mistakes_are_one_line(tmp_path, monkeypatch, capsys, args, needle):
    (tmp_path / 'bad_vehicle.yaml').write_text('mass: [unclosed\n')
    (tmp_path / 'bad_scenario.yaml').write_text('/**/planner:\n  trajectory: hover\n')
    args = [{'BADFILE': str(tmp_path / 'bad_vehicle.yaml'),
             'BADSCENARIO': str(tmp_path / 'bad_scenario.yaml')}.get(a, a) for a in args]
    monkeypatch.chdir(tmp_path)
    rc = cli.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert needle in err[0] and err[0].startswith('quad-flight: error: ')
    assert not (tmp_path / 'runs').exists()


def test_list_scenarios(capsys):
    assert cli.main(['--list-scenarios']) == 0
    out = capsys.readouterr().out
    for name in ('hover', 'takeoff_land', 'circle', 'figure8', 'helix', 'goal'):
        assert re.search(rf'^{name}\s+\d+\.\d s  \S', out, re.M), name


def test_node_rejecting_a_parameter_is_a_user_mistake(tmp_path):
    """A bad value only a node can judge (here the planner's range check) ends the run with
    that node's one-line error and exit 2."""
    p, _ = run_cli(['--scenario', 'hover', '--set', 'planner.radius_m=-5.0', '--name', 'bad',
                    '--no-figures'], tmp_path, timeout=120)
    assert p.returncode == 2, p.stderr
    assert 'radius_m' in p.stderr and 'Traceback' not in p.stderr
    assert len([ln for ln in p.stderr.splitlines() if 'error' in ln.lower()]) == 1, p.stderr


# ---------------------------------------------------------------------------
# Ctrl-C
# ---------------------------------------------------------------------------

def _processes_mentioning(text: str) -> list[int]:
    pids = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if text.encode() in (d / 'cmdline').read_bytes():
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def test_ctrl_c_stops_everything_and_leaves_a_finished_recording(tmp_path):
    p = subprocess.Popen([QUAD_FLIGHT, '--scenario', 'figure8', '--duration', '60', '--name',
                          'interrupted'], cwd=tmp_path, env=env_for_test(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines, seen = [], threading.Event()

    def read():
        for line in p.stderr:
            lines.append(line)
            m = re.search(r'sim\s+([0-9.]+) /', line)
            if m and float(m.group(1)) >= 1.0:
                seen.set()
    t = threading.Thread(target=read, daemon=True)
    t.start()
    try:
        assert seen.wait(120), ''.join(lines)
        p.send_signal(signal.SIGINT)
        rc = p.wait(90)
    finally:
        if p.poll() is None:
            p.kill()
    t.join(10)
    err = ''.join(lines)
    assert rc == 130, err
    assert 'Traceback' not in err
    mcap = tmp_path / 'runs' / 'interrupted.mcap'
    from quad_record.reader import Recording
    rec = Recording(mcap)
    n = sum(1 for _ in rec.messages(topics={'/odom_ned'}))
    assert rec.truncation is None, rec.truncation
    assert n >= 400
    # finished file: the independent reader finds its summary (message index)
    from mcap.reader import make_reader
    with open(mcap, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > n
    assert not _processes_mentioning(str(tmp_path)), 'node processes left running'


# ---------------------------------------------------------------------------
# composed and multi-vehicle
# ---------------------------------------------------------------------------

def test_composed_runs_all_nodes_in_one_process(tmp_path):
    p, wall = run_cli(['--scenario', 'figure8', '--duration', '2', '--composed', '--name', 'c',
                       '--no-figures'], tmp_path)
    print(f'\ncomposed 2 s figure-8: {wall:.1f} s wall')
    assert p.returncode == 0, p.stderr[-3000:]
    assert sorted(f.name for f in (tmp_path / 'runs' / 'c' / 'logs').iterdir()) == ['composed.log']
    stamps = independent_odom_stamps(tmp_path / 'runs' / 'c.mcap')
    assert max(stamps) >= 2e9 and len(set(stamps)) >= 800
    assert 'position error [m]' in p.stdout


def test_composed_holds_its_simulator_for_a_watcher_in_another_process(tmp_path):
    """A 'watch' entry holds the composed simulator until that node, in another process,
    has subscribed its topics, so the watcher sees /clock from t = 0. quad-flight's own
    /clock monitor is such a watcher: a short composed flight that ended before the
    monitor had matched /clock (volatile) was once called stalled. The watcher here
    subscribes only once the composed stack is ready, the moment the simulator used to
    be unpaused (it says so)."""
    import json

    from rosgraph_msgs.msg import Clock

    from helpers_ros import NS, WAIT_S, Probe, World, node_argv, reliable, stamp_ns, wait_for

    def ros_args(executable, params=None):
        a = node_argv(executable, 'hover', params)
        return a[a.index('--ros-args'):]
    w = World(tmp_path, probe=False)
    try:
        doc = [{'role': 'planner', 'args': ros_args('planner_node')},
               {'role': 'controller', 'args': ros_args('controller_node')},
               {'role': 'sim', 'args': ros_args('dynamics_node', {'max_sim_time_s': 0.5})},
               {'role': 'watch', 'node': 'late_watcher', 'topics': ['/clock']}]
        w.start('composed', [sys.executable, '-m', 'quad_mission.composed', json.dumps(doc)])
        probe = Probe(w.env, name='late_watcher')
        try:
            wait_for(lambda: 'waiting for late_watcher to subscribe /clock' in
                     w.procs['composed'].text(), WAIT_S, 'the composed start gate',
                     w.alive())
            # the simulator is still paused: the gate holds it for the watcher
            from rcl_interfaces.srv import GetParameters
            got = probe.call(GetParameters, '/dynamics_node/get_parameters',
                             GetParameters.Request(names=['paused']))
            assert [v.bool_value for v in got.values] == [True], 'unpaused before the watcher'
            clocks = probe.subscribe('/clock', Clock, reliable())
            probe.wait_until(lambda: clocks and stamp_ns(clocks[-1][1].clock) >= NS // 2,
                             what='/clock at the end of the flight', procs=w.alive())
            seen = [stamp_ns(m.clock) for _, m in clocks]
        finally:
            probe.close()
        assert seen[0] == 0, f'the watcher first saw /clock at {seen[0] / NS:.3f} s'
        # (a /clock repeated back to back is the held state's re-send, issue 16)
        new = [t for i, t in enumerate(seen) if i == 0 or t != seen[i - 1]]
        assert new == sorted(set(seen)) and len(new) == 251, (len(new), seen[:3])
        assert w.procs['composed'].stop() == 0, w.procs['composed'].tail()
    finally:
        w.close()


def test_two_vehicles_fly_in_one_world_with_one_clock_and_common_stamps(tmp_path):
    p, wall = run_cli(['--scenario', 'hover', '--duration', '2', '--vehicles', '2', '--name',
                       'two', '--no-figures'], tmp_path)
    print(f'\ntwo vehicles, 2 s hover: {wall:.1f} s wall')
    assert p.returncode == 0, p.stderr[-3000:]
    mcap = tmp_path / 'runs' / 'two.mcap'
    # one simulator (world mode) for both, per-vehicle planner and controller
    assert sorted(f.name for f in (tmp_path / 'runs' / 'two' / 'logs').iterdir()) == [
        'dynamics_node.log', 'recorder.log', 'uav1.controller.log', 'uav1.planner.log',
        'uav2.controller.log', 'uav2.planner.log']
    from mcap.reader import make_reader
    from mcap_ros2.reader import read_ros2_messages
    with open(mcap, 'rb') as f:
        topics = sorted(c.topic for c in make_reader(f).get_summary().channels.values())
    assert [t for t in topics if t.endswith('clock')] == ['/clock'], topics
    assert '/odom_ned' not in topics
    frames, stamps = {}, {}
    for m in read_ros2_messages(str(mcap), topics=['/uav1/odom_ned', '/uav2/odom_ned']):
        o = m.ros_msg
        frames.setdefault(m.channel.topic, set()).add(
            (o.header.frame_id, o.child_frame_id, round(o.pose.pose.position.y, 3)))
        stamps.setdefault(m.channel.topic, set()).add(conv_stamp(o))
    assert frames['/uav1/odom_ned'] == {('uav1/map_ned', 'uav1/base_link_frd', 0.0)}
    assert frames['/uav2/odom_ned'] == {('uav2/map_ned', 'uav2/base_link_frd', 3.0)}
    # the common lockstep: identical stamp sets, complete from t=0 to the duration
    assert stamps['/uav1/odom_ned'] == stamps['/uav2/odom_ned'] == set(
        range(0, 2_000_000_001, 2_000_000))
    clock = {m.ros_msg.clock.sec * 10 ** 9 + m.ros_msg.clock.nanosec
             for m in read_ros2_messages(str(mcap), topics=['/clock'])}
    assert clock == stamps['/uav1/odom_ned']
    assert p.stdout.count('position error [m]') == 2


def conv_stamp(msg) -> int:
    return msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec


@pytest.mark.parametrize('jit', ['1', '0'])
def test_warm_compiles_or_loads_every_kernel(jit):
    """quad_mission.warm (run by scripts/setup.sh) exits 0 with and without numba."""
    env = dict(os.environ, QUAD_FLIGHT_NO_JIT='0' if jit == '1' else '1')
    r = subprocess.run([sys.executable, '-m', 'quad_mission.warm'], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert ('compiled or loaded' if jit == '1' else 'numba off') in r.stderr
