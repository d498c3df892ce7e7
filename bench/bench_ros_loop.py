#!/usr/bin/env python3
"""ROS closed loop vs the middleware floor (issue 8, benchmark 3; a script, not a test).

Lockstep cycle time of the full graph (dynamics_node, planner_node, controller_node,
recorder; as separate processes and composed in one process by quad_mission.composed)
against a bare ping-pong of the same messages between the same number of processes on the
same executor (rclpy's EventsExecutor through spin_once loops, as the nodes use it), in one
run, repeats interleaved (so a change of the shared machine's load hits every case alike).

Cases (500 Hz control, i.e. 2 ms of sim time per cycle):

* floor2    ping (Odometry odom_ned, the sim's QoS) -> pong (JointState motor_speeds back,
            same stamp) -> ping: the per-cycle path sim -> controller -> sim, nothing else.
* floor4    floor2 plus two passive processes: an Odometry subscriber of odom_ned (where the
            planner sits: it takes every odom_ned, publishing a horizon only every ~0.25 s)
            and a raw subscriber of both topics with the recorder's QoS (the recorder).
            Same number of processes as the graph: THE floor the goal refers to.
* floor4+   floor4 with the ping also publishing what the sim publishes every cycle
            (/clock, odom ENU, imu; the listener records them too): the messaging the
            graph does, without any node code.
* graph     the real nodes, circle scenario (quad_mission/scenarios/circle.yaml).
* each also composed: all nodes in one process on one executor ('composed' rows; the
  graph through ``python -m quad_mission.composed``).

Graph timing: sim time progress vs wall time over a fixed number of cycles after warm-up:
the window is found from /clock (best-effort depth-1 subscription of this process, polled
at 20 Hz), the cycle time taken from the recording (odom_ned: header stamp vs publish_time =
the sim's send time), cross-checked against the /clock window. CPU per cycle of every
process from /proc/<pid>/task/*/schedstat over the same window (on-CPU time of all threads;
the main thread's run-queue wait = time lost to other load on the shared machine).

Profile (untimed runs after the repeats): floor4 and the graph once more with every node
under thread-CPU instrumentation (``--instrument``: the executor's spin_once, every
callback, every publish and the node functions in INSTRUMENT are timed with
time.thread_time_ns, snapshots at the window's ends through SIGUSR1), which splits each
process's main-thread CPU into executor (take + deserialise + dispatch), publish and node
code. ``--pyspy`` adds one py-spy run per graph mode (``pip install py-spy``; attached to
every node process, --nonblocking; a function's share of the samples times the process's
main-thread CPU per cycle).

Usage: .venv/bin/python bench/bench_ros_loop.py [--repeats 3] [--cycles 1000] [--no-profile] [--pyspy]
Writes bench/results/ros_loop.json and the 'ros_loop' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import queue
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import (REPO_DIR, fmt_stats, machine_info, md_table, section_header,  # noqa: E402
                          summarize, update_section, write_json)

PERIOD_NS = 2_000_000           # 500 Hz control
NS = 1_000_000_000
VENV_BIN = Path(sys.executable).parent
SCENARIO = REPO_DIR / 'quad_mission' / 'scenarios' / 'circle.yaml'
RUN_TIMEOUT_S = 90.0
#: Topics the simulator publishes (announced before it starts, as quad-flight does, so the
#: recorder is subscribed to them before the lockstep starts).
SIM_TOPICS = (('/odom_ned', 'nav_msgs.msg', 'Odometry', 'STATE_QOS'),
              ('/odom', 'nav_msgs.msg', 'Odometry', 'STATE_QOS'),
              ('/imu', 'sensor_msgs.msg', 'Imu', 'STATE_QOS'),
              ('/gps', 'sensor_msgs.msg', 'NavSatFix', 'STATE_QOS'),
              ('/clock', 'rosgraph_msgs.msg', 'Clock', 'CLOCK_PUB_QOS'))


# ===========================================================================
# child side: ping / pong / listener nodes (one or several per process)
# ===========================================================================

def _recorder_qos():
    """What quad_record.recorder_node subscribes with for a reliable volatile publisher."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def _make_child_nodes(spec, stats=None):
    """Nodes of the floor cases. ping: the simulator's side (Odometry out, JointState in,
    optionally the sim's other per-cycle topics); pong: the controller's side; listen_odom:
    a typed Odometry subscriber (the planner's place); listen_raw: raw subscriptions with the
    recorder's QoS (the recorder's place)."""
    import numpy as np
    from nav_msgs.msg import Odometry
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import Imu, JointState

    from quad_core.types import MotorCommand, VehicleState
    from quad_core.vehicle import load_vehicle
    from quad_ros import conversions as conv
    from quad_ros.qos import CLOCK_PUB_QOS, COMMAND_QOS, STATE_QOS

    veh = load_vehicle('crazyflie')
    w = veh.hover_rotor_speed_radps
    state = VehicleState.at_rest((1.0, 0.0, -1.0), 0.0, (w, w, w, w))

    class Ping(Node):
        def __init__(self, d):
            super().__init__('ping')
            self.warmup, self.cycles, self.expect = d['warmup'], d['cycles'], d['expect']
            self.extras = d['extras']
            self.odom = conv.state_to_odometry_ned(state, 0)
            self.pub = self.create_publisher(Odometry, 'odom_ned', STATE_QOS)
            self.pubs = {'odom_ned': self.pub}
            if self.extras:
                self.clock = conv.clock_message(0)
                self.enu = conv.state_to_odometry_enu(state, 0)
                self.imu = conv.imu_message(0, np.zeros(3), np.array([0.0, 0.0, -9.80665]))
                self.pubs['/clock'] = self.p_clock = self.create_publisher(ClockMsg, '/clock',
                                                                           CLOCK_PUB_QOS)
                self.pubs['odom'] = self.p_enu = self.create_publisher(Odometry, 'odom', STATE_QOS)
                self.pubs['imu'] = self.p_imu = self.create_publisher(Imu, 'imu', STATE_QOS)
            self.create_subscription(JointState, 'motor_speeds', self.on_cmd, COMMAND_QOS)
            self.t = 0
            self.k = 0
            self.times = []
            self.done = False
            self.started = False
            self.ready_at = None
            self.last_send = 0.0
            self.create_timer(0.05, self.on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))

        def ready(self):
            if self.count_publishers('motor_speeds') < 1:
                return False
            return all(self.pubs[t].get_subscription_count() >= n for t, n in self.expect.items())

        def on_timer(self):
            now = time.monotonic()
            if not self.started:
                if self.ready_at is None and self.ready():
                    self.ready_at = now
                    print('READY', flush=True)
                if self.ready_at is not None and now - self.ready_at > 0.3:
                    self.started = True
                    self.send()
            elif not self.done and now - self.last_send > 0.2:
                self.pub.publish(self.odom)       # as the sim: re-send while waiting
                self.last_send = now

        def send(self):
            t = self.t
            conv.ns_to_time(t, self.odom.header.stamp)
            self.pub.publish(self.odom)
            if self.extras:
                self.p_clock.publish(conv.clock_message(t, out=self.clock))
                conv.ns_to_time(t, self.enu.header.stamp)
                self.p_enu.publish(self.enu)
                conv.ns_to_time(t, self.imu.header.stamp)
                self.p_imu.publish(self.imu)
            self.last_send = time.monotonic()

        def on_cmd(self, msg):
            s = msg.header.stamp
            if self.done or s.sec * NS + s.nanosec != self.t:
                return
            self.times.append(time.perf_counter_ns())
            self.k += 1
            if self.k == self.warmup:
                print('START', flush=True)
            elif self.k == self.warmup + self.cycles:
                print('END', flush=True)
                self.done = True
                return
            self.t += PERIOD_NS
            self.send()

        def result(self):
            t = self.times[self.warmup - 1:]
            dt = [(b - a) * 1e-9 for a, b in zip(t, t[1:])]
            return {'cycles': len(dt), 'window_s': (t[-1] - t[0]) * 1e-9,
                    'cycle_s': (t[-1] - t[0]) * 1e-9 / len(dt),
                    'cycle_median_s': statistics.median(dt),
                    'cycle_p99_s': sorted(dt)[int(0.99 * (len(dt) - 1))],
                    'cycle_max_s': max(dt)}

    class Pong(Node):
        def __init__(self, d):
            super().__init__('pong')
            self.msg = conv.motor_command_to_joint_state(MotorCommand(np.array([w, w, w, w])), 0)
            self.pub = self.create_publisher(JointState, 'motor_speeds', COMMAND_QOS)
            self.create_subscription(Odometry, 'odom_ned', self.on_odom, STATE_QOS)

        def on_odom(self, msg):
            self.msg.header.stamp = msg.header.stamp
            self.pub.publish(self.msg)

    class ListenOdom(Node):
        def __init__(self, d):
            super().__init__('listen_odom')
            self.n = 0
            self.create_subscription(Odometry, 'odom_ned', self.on_msg, STATE_QOS)

        def on_msg(self, msg):
            self.n += 1

    types = {'Odometry': Odometry, 'JointState': JointState, 'Clock': ClockMsg, 'Imu': Imu}

    class ListenRaw(Node):
        def __init__(self, d):
            super().__init__('listen_raw')
            self.n = 0
            for topic, typ in d['topics']:
                self.create_subscription(types[typ], topic, self.on_msg, _recorder_qos(), raw=True)

        def on_msg(self, raw):
            self.n += 1

    kinds = {'ping': Ping, 'pong': Pong, 'listen_odom': ListenOdom, 'listen_raw': ListenRaw}
    if stats is not None:        # callbacks timed like the graph's (thread CPU, inclusive)
        tt = time.thread_time_ns

        def timed(key, f):
            st = stats.setdefault(key, [0, 0])

            def w(*a):
                t0 = tt()
                try:
                    return f(*a)
                finally:
                    st[1] += tt() - t0
                    st[0] += 1
            return w
        Ping.on_cmd = timed('ping: on_cmd (callback)', Ping.on_cmd)
        Pong.on_odom = timed('pong: on_odom (callback)', Pong.on_odom)
        ListenOdom.on_msg = timed('listen_odom: on_msg (callback)', ListenOdom.on_msg)
        ListenRaw.on_msg = timed('listen_raw: on_msg (callback)', ListenRaw.on_msg)
    return [kinds[d['kind']](d) for d in spec['nodes']]


def child_main(spec: dict) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    stats = None
    if spec.get('instrument'):
        stats = _install_instrumentation([])
    rclpy.init()
    nodes = _make_child_nodes(spec, stats)
    if stats is not None:
        out = os.environ['BENCH_INSTR_OUT']

        def dump(signum, frame):
            with open(out, 'a') as f:
                f.write(json.dumps({'main_cpu_ns': time.thread_time_ns(), 'stats': stats}) + '\n')
        signal.signal(signal.SIGUSR1, dump)
    import rclpy.experimental
    ex = rclpy.experimental.EventsExecutor()
    for n in nodes:
        ex.add_node(n)
    ping = next((n for n in nodes if type(n).__name__ == 'Ping'), None)
    ctx = rclpy.get_default_context()
    try:
        while ctx.ok() and not (ping is not None and ping.done):
            ex.spin_once(0.25)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    if ping is not None and ping.done:
        print('RESULT ' + json.dumps(ping.result()), flush=True)
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()
    return 0


# ===========================================================================
# child side: instrumented nodes (thread CPU time of chosen functions)
# ===========================================================================

#: (module, attribute path, key) of the functions timed per role. Patched before the nodes
#: exist, so bound methods handed to rclpy (callbacks) are the timed ones. Times are
#: inclusive (a timed function inside another counts in both).
INSTRUMENT = {
    'sim': [('quad_sim.node', 'DynamicsNode._on_command', 'sim: _on_command (callback)'),
            ('quad_sim.node', 'DynamicsNode._on_watchdog', 'sim: _on_watchdog (timer)'),
            ('quad_sim.node', '_Vehicle.advance', 'sim: advance (physics, 2 RK4 steps)'),
            ('quad_sim.node', '_Vehicle.publish_state', 'sim: publish_state'),
            # the nodes' raw CDR paths (quad_ros.cdr): encoders, decoders
            ('quad_ros.cdr', 'OdometryEncoder.__call__', 'sim: encode odom_ned + odom'),
            ('quad_sim.node', 'ned_frd_to_enu_flu_unchecked', 'sim: NED/FRD -> ENU/FLU'),
            ('quad_ros.cdr', 'ImuEncoder.__call__', 'sim: encode imu'),
            ('quad_ros.cdr', 'decode_motor_speeds', 'sim: decode motor_speeds'),
            ('quad_sim.dynamics', 'QuadDynamics.specific_force_frd', 'sim: specific_force_frd')],
    'controller': [
        ('quad_control.node', 'ControllerNode._on_odom', 'controller: _on_odom (callback)'),
        ('quad_control.node', 'ControllerNode._on_setpoint', 'controller: _on_setpoint (callback)'),
        ('quad_control.node', 'ControllerNode._on_wait_timer', 'controller: _on_wait_timer (timer)'),
        ('quad_ros.cdr', 'decode_odometry_ned', 'controller: decode odom_ned'),
        ('quad_ros.cdr', 'decode_trajectory', 'controller: decode setpoint horizon'),
        ('quad_control.horizon', 'HorizonStore.find', 'controller: HorizonStore.find'),
        ('quad_control.rotor_estimate', 'RotorSpeedModel.estimate', 'controller: RotorSpeedModel.estimate'),
        ('quad_control.rotor_estimate', 'RotorSpeedModel.commanded', 'controller: RotorSpeedModel.commanded'),
        ('quad_control.se3', 'SE3Controller.update', 'controller: SE3Controller.update'),
        ('quad_ros.cdr', 'motor_speeds_bytes', 'controller: encode motor_speeds')],
    'planner': [('quad_planner.node', 'PlannerNode._on_odom', 'planner: _on_odom (callback)'),
                ('quad_planner.node', 'PlannerNode._publish_horizon', 'planner: _publish_horizon'),
                ('quad_planner.planning', 'PlanSchedule.horizon', 'planner: PlanSchedule.horizon (setpoints)'),
                ('quad_ros.cdr', 'setpoints_to_trajectory_bytes',
                 'planner: encode setpoint horizon')],
    'recorder': [('quad_record.recorder_node', 'RecorderNode._discover', 'recorder: _discover (timer)'),
                 ('quad_record.recorder_node', 'RecorderNode._on_flush', 'recorder: _on_flush (timer)'),
                 ('quad_record.bag', 'BagWriter.write', 'recorder: BagWriter.write')],
}


def _install_instrumentation(roles):
    """Patch the functions of ``roles`` (and Publisher.publish per topic, the executor's
    spin_once, the recorder's callbacks) with thread-CPU timers; returns the stats dict
    {key: [calls, thread cpu ns]}."""
    import functools
    import importlib

    import rclpy.experimental
    import rclpy.publisher
    tt = time.thread_time_ns
    stats: dict = {}

    def timed(key, f):
        st = stats.setdefault(key, [0, 0])

        @functools.wraps(f)
        def w(*a, **k):
            t0 = tt()
            try:
                return f(*a, **k)
            finally:
                st[1] += tt() - t0
                st[0] += 1
        return w

    for role in roles:
        for mod, attr, key in INSTRUMENT[role]:
            m = importlib.import_module(mod)
            owner, _, name = attr.rpartition('.')
            obj = getattr(m, owner) if owner else m
            setattr(obj, name, timed(key, getattr(obj, name)))
    pub_orig = rclpy.publisher.Publisher.publish
    topic_keys: dict = {}

    def publish(self, msg):
        k = topic_keys.get(id(self))
        if k is None:
            k = topic_keys[id(self)] = stats.setdefault(
                f'{self.logger_name}: publish {self.topic_name}', [0, 0])
        t0 = tt()
        try:
            return pub_orig(self, msg)
        finally:
            k[1] += tt() - t0
            k[0] += 1
    rclpy.publisher.Publisher.publish = publish
    if 'recorder' in roles:
        from quad_record import recorder_node as rn
        mk = rn.RecorderNode._make_callback

        def make_cb(self, name, record, is_clock):
            return timed('recorder: on_message (callback)', mk(self, name, record, is_clock))
        rn.RecorderNode._make_callback = make_cb
    real_factory = rclpy.experimental.EventsExecutor
    spin_key = stats.setdefault('executor: spin_once (everything on the main thread)', [0, 0])

    class EventsExecutor:        # the name spin_node checks
        def __init__(self, *a, **k):
            self._ex = real_factory(*a, **k)

        def spin_once(self, timeout_sec=None):
            t0 = tt()
            try:
                return self._ex.spin_once(timeout_sec)
            finally:
                spin_key[1] += tt() - t0
                spin_key[0] += 1

        def __getattr__(self, name):
            return getattr(self._ex, name)
    rclpy.experimental.EventsExecutor = EventsExecutor
    # cost of one timer pair, to state the instrumentation overhead
    t0 = tt()
    for _ in range(2000):
        tt()
    stats['_timer_call_ns'] = [1, (tt() - t0) / 2000]
    return stats


def instrument_main(role: str, argv: list) -> int:
    """Run one node (or 'composed') with instrumentation; SIGUSR1 writes a snapshot of the
    stats (JSON line appended to $BENCH_INSTR_OUT)."""
    roles = list(INSTRUMENT) if role == 'composed' else [role]
    stats = _install_instrumentation(roles)
    out = os.environ['BENCH_INSTR_OUT']

    def dump(signum, frame):
        with open(out, 'a') as f:
            f.write(json.dumps({'main_cpu_ns': time.thread_time_ns(),
                                'stats': stats}) + '\n')
    signal.signal(signal.SIGUSR1, dump)
    if role == 'composed':
        from quad_mission import composed
        return composed.main(argv)
    mod = {'sim': 'quad_sim.node', 'controller': 'quad_control.node',
           'planner': 'quad_planner.node', 'recorder': 'quad_record.recorder_node'}[role]
    import importlib
    return importlib.import_module(mod).main([role, *argv])


# ===========================================================================
# parent side: processes, CPU accounting, domains
# ===========================================================================

def thread_cpu_ns(pid: int) -> tuple[int, int, int]:
    """(main thread on-CPU, other threads on-CPU, main thread waiting for a CPU) [ns] of a
    process, from /proc/<pid>/task/<tid>/schedstat (ns on a CPU, ns runnable on a run
    queue). The wait is the time lost to other load on the machine."""
    main = other = wait = 0
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return 0, 0, 0
    for tid in tids:
        try:
            with open(f'/proc/{pid}/task/{tid}/schedstat') as f:
                fields = f.read().split()
            ns, rq = int(fields[0]), int(fields[1])
        except (OSError, ValueError, IndexError):
            continue
        if int(tid) == pid:
            main += ns
            wait += rq
        else:
            other += ns
    return main, other, wait


class Child:
    """A started process (own session, so its whole group can be signalled)."""

    def __init__(self, name: str, argv: list, env: dict, log_dir: Path, stdout_pipe=False):
        self.name = name
        self.log = open(log_dir / f'{name}.log', 'wb')
        self.lines: queue.Queue = queue.Queue()
        self.proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE if stdout_pipe else self.log,
                                     stderr=self.log, start_new_session=True)
        if stdout_pipe:
            threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.put(line.decode(errors='replace').strip())
        self.lines.put(None)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig):
        if self.alive():
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout_s: float = 10.0):
        """SIGINT, then SIGTERM, then SIGKILL (this process group only)."""
        for sig, t in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            self.signal(sig)
            try:
                self.proc.wait(t)
            except subprocess.TimeoutExpired:
                pass
        self.log.close()

    def tail(self, n=8) -> str:
        try:
            return '\n'.join(Path(self.log.name).read_text(errors='replace').splitlines()[-n:])
        except OSError:
            return ''


def stop_all(children):
    for c in children:
        c.stop()


_used_domains: set = set()


def ros_env(domain: int) -> dict:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


class Monitor:
    """This script's own rclpy context in a given domain: graph queries, the announcer and
    the /clock watch (best effort, depth 1, polled)."""

    def __init__(self, domain: int, clock: bool = False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('bench_monitor', context=self.ctx,
                                      start_parameter_services=False)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.sim_ns = None
        if clock:
            from rosgraph_msgs.msg import Clock

            from quad_ros.qos import CLOCK_SUB_QOS
            self.node.create_subscription(Clock, '/clock', self._on_clock, CLOCK_SUB_QOS)

    def _on_clock(self, msg):
        self.sim_ns = msg.clock.sec * NS + msg.clock.nanosec

    def spin_once(self, timeout_s: float):
        self.ex.spin_once(timeout_sec=timeout_s)

    def poll(self, wait_s: float = 0.05):
        """Sleep wait_s, then take what is queued; returns (perf_counter, latest sim ns)."""
        time.sleep(wait_s)
        for _ in range(4):
            self.ex.spin_once(timeout_sec=0.0)
        return time.perf_counter(), self.sim_ns

    def foreign_nodes(self, settle_s: float = 0.4) -> list:
        end = time.monotonic() + settle_s
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)
        return [n for n, _ in self.node.get_node_names_and_namespaces() if n != 'bench_monitor']

    def close(self):
        import rclpy
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def open_monitor(clock: bool = False) -> tuple[int, Monitor]:
    """A random domain in 60..99 on which this host shows no other nodes (other helpers'
    runs), and this script's monitor in it."""
    for _ in range(12):
        cand = [d for d in range(60, 100) if d not in _used_domains] or list(range(60, 100))
        d = random.choice(cand)
        _used_domains.add(d)
        m = Monitor(d, clock)
        if not m.foreign_nodes():
            return d, m
        m.close()
    raise RuntimeError('no free ROS domain in 60..99')


def cpu_snapshot(children) -> dict:
    return {c.name: thread_cpu_ns(c.pid) for c in children}


def cpu_per_cycle(a: dict, b: dict, cycles: int) -> dict:
    """{name: {'main_us', 'other_us', 'total_us', 'main_wait_us'}} per cycle between two
    snapshots (on-CPU time; main_wait_us = main thread runnable but not running)."""
    out = {}
    for k in a:
        m, o, w = ((b[k][i] - a[k][i]) / cycles / 1e3 for i in range(3))
        out[k] = {'main_us': m, 'other_us': o, 'total_us': m + o, 'main_wait_us': w}
    return out


def _wait(cond, timeout_s, what, children=(), step=None):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        for c in children:
            if not c.alive():
                raise RuntimeError(f'{c.name} exited ({c.proc.returncode}) while waiting for '
                                   f'{what}:\n{c.tail()}')
        if step is not None:
            step()
        else:
            time.sleep(0.05)
    raise RuntimeError(f'timed out waiting for {what}')


# ===========================================================================
# floor runs
# ===========================================================================

def floor_specs(variant: str, warmup: int, cycles: int) -> list[dict]:
    extras = variant == 'floor4+'
    raw_topics = [['odom_ned', 'Odometry'], ['motor_speeds', 'JointState']]
    if extras:
        raw_topics += [['/clock', 'Clock'], ['odom', 'Odometry'], ['imu', 'Imu']]
    listeners = variant != 'floor2'
    expect = {'odom_ned': 3 if listeners else 1}
    if extras:
        expect.update({'/clock': 1, 'odom': 1, 'imu': 1})
    nodes = [{'kind': 'ping', 'warmup': warmup, 'cycles': cycles, 'extras': extras,
              'expect': expect}, {'kind': 'pong'}]
    if listeners:
        nodes += [{'kind': 'listen_odom'}, {'kind': 'listen_raw', 'topics': raw_topics}]
    return nodes


def run_floor(variant: str, composed: bool, warmup: int, cycles: int, log_dir: Path,
              instrument: bool = False) -> dict:
    domain, mon = open_monitor()
    env = ros_env(domain)
    me = [sys.executable, str(Path(__file__).resolve()), '--child']
    nodes = floor_specs(variant, warmup, cycles)
    groups = [nodes] if composed else [[n] for n in nodes]
    children = []
    files = {}
    try:
        # Subscribers first, the ping last (as the sim starts last).
        for g in sorted(groups, key=lambda g: g[0]['kind'] == 'ping'):
            name = 'composed' if composed else g[0]['kind']
            e = env
            if instrument:
                files[name] = log_dir / f'instr_{variant}_{domain}_{name}.jsonl'
                e = dict(env, BENCH_INSTR_OUT=str(files[name]))
            children.append(Child(name, me + [json.dumps({'nodes': g, 'instrument': instrument})],
                                  e, log_dir, stdout_pipe=any(n['kind'] == 'ping' for n in g)))
        ping = next(c for c in children if c.name in ('ping', 'composed'))
        snaps, result = {}, None
        end = time.monotonic() + RUN_TIMEOUT_S
        while result is None:
            try:
                line = ping.lines.get(timeout=max(0.1, end - time.monotonic()))
            except queue.Empty:
                line = None
            if line is None:
                raise RuntimeError(f'{variant}: ping gave no result:\n{ping.tail()}')
            if line in ('START', 'END'):
                snaps[line] = cpu_snapshot(children)
                if instrument:
                    for c in children:
                        os.kill(c.pid, signal.SIGUSR1)
            elif line.startswith('RESULT '):
                result = json.loads(line[len('RESULT '):])
        result['cpu_per_cycle'] = cpu_per_cycle(snaps['START'], snaps['END'], cycles)
        result['domain'] = domain
        if instrument:
            time.sleep(0.3)      # the other processes write their END snapshot
            result['instrument'] = _instrument_result(files, cycles)
        return result
    finally:
        stop_all(children)
        mon.close()


# ===========================================================================
# graph runs
# ===========================================================================

def node_args(role: str, out: Path | None = None) -> list[str]:
    a = ['--ros-args', '-r', '__ns:=/', '--params-file', str(SCENARIO), '-p', 'vehicle:=crazyflie']
    if role == 'recorder':
        a += ['-p', f'output:={out}', '-p', 'overwrite:=true', '-p', 'use_sim_time:=true',
              '-p', 'discovery_period_s:=0.1']
    return a


def _announce(mon: Monitor) -> list:
    import importlib

    from quad_ros import qos
    return [mon.node.create_publisher(getattr(importlib.import_module(m), c), t, getattr(qos, q))
            for t, m, c, q in SIM_TOPICS]


def _stack_ready(node) -> bool:
    names = {n for n, _ in node.get_node_names_and_namespaces()}
    if not {'planner', 'controller', 'recorder'} <= names:
        return False

    def subs(t):
        return {i.node_name for i in node.get_subscriptions_info_by_topic(t)}
    if 'controller' not in subs('/setpoint'):
        return False
    return all('recorder' in subs(t) for t in ('/setpoint', '/motor_speeds', '/planned_path',
                                              *(t for t, *_ in SIM_TOPICS)))


def _odom_timing(mcap_path: Path, s_a: int, s_b: int) -> dict:
    """Cycle time from the recording: odom_ned header stamp (sim) vs publish_time (the sim's
    send time, wall clock), first message of each stamp, over sim times [s_a, s_b]."""
    import struct

    from mcap.reader import make_reader
    first = {}
    with open(mcap_path, 'rb') as f:
        for _, ch, m in make_reader(f).iter_messages(topics=['/odom_ned'], log_time_order=False):
            sec, nsec = struct.unpack_from('<iI', m.data, 4)
            first.setdefault(sec * NS + nsec, m.publish_time)
    st = sorted(t for t in first if s_a <= t <= s_b)
    if len(st) < 10:
        return {}
    pub = [first[t] for t in st]
    dt = sorted((b - a) * 1e-9 for a, b in zip(pub, pub[1:]))
    n = (st[-1] - st[0]) // PERIOD_NS
    return {'cycles': n, 'cycle_s': (pub[-1] - pub[0]) * 1e-9 / n,
            'cycle_median_s': dt[len(dt) // 2], 'cycle_p99_s': dt[int(0.99 * (len(dt) - 1))],
            'cycle_max_s': dt[-1], 'missing_stamps': n + 1 - len(st)}


def run_graph(composed: bool, warmup: int, cycles: int, log_dir: Path, work: Path,
              profile: str | None = None, profile_s: float = 4.0, profile_rate: int = 200) -> dict:
    """One graph run. profile: None (timed run), 'pyspy' (py-spy attached for profile_s
    after the window) or 'instrument' (nodes run with thread-CPU timers, see INSTRUMENT;
    snapshots at the window's ends)."""
    domain, mon = open_monitor(clock=True)
    env = ros_env(domain)
    tag = f'{"composed" if composed else "procs"}_{profile or "timed"}_{domain}'
    out = work / f'graph_{tag}.mcap'
    children = []
    instr_files = {}

    def launch(name, role, exe_argv, args):
        e = env
        if profile == 'instrument':
            instr_files[name] = log_dir / f'instr_{tag}_{name}.jsonl'
            e = dict(env, BENCH_INSTR_OUT=str(instr_files[name]))
            exe_argv = [sys.executable, str(Path(__file__).resolve()), '--instrument',
                        json.dumps({'role': role, 'argv': args})]
        else:
            exe_argv = exe_argv + args
        children.append(Child(name, exe_argv, e, log_dir))

    t_launch = time.monotonic()
    try:
        if composed:
            doc = [{'role': r, 'args': node_args(r, out)}
                   for r in ('recorder', 'planner', 'controller', 'sim')]
            launch('composed', 'composed', [sys.executable, '-m', 'quad_mission.composed'],
                   [json.dumps(doc)])
        else:
            pubs = _announce(mon)
            for role, exe in (('recorder', 'recorder'), ('planner', 'planner_node'),
                              ('controller', 'controller_node')):
                launch(role, role, [str(VENV_BIN / exe)], node_args(role, out))
            _wait(lambda: _stack_ready(mon.node), 60.0, 'the stack', children,
                  step=lambda: mon.ex.spin_once(timeout_sec=0.05))
            # As quad-flight does (quad_mission.gate.open_gate): the simulator starts paused
            # and is unpaused once it is on the graph, holding its first state until it sees
            # the subscriptions this process sees. Unpaused at launch, a new simulator was
            # seen to miss the recorder for seconds (discovery is per participant pair; a
            # lost first reply is repeated only at the next announcement), so the recorder
            # lost the start and, in 25-50 % of runs here, never got /clock.
            launch('sim', 'sim', [str(VENV_BIN / 'dynamics_node')],
                   node_args('sim') + ['-p', 'paused:=true'])
            _wait(lambda: 'dynamics_node' in {n for n, _ in mon.node.get_node_names_and_namespaces()},
                  60.0, 'the simulator', children, step=lambda: mon.ex.spin_once(timeout_sec=0.05))
            from quad_mission.gate import GRAPH_SETTLE_S, set_parameters, unpause_values
            end = time.monotonic() + GRAPH_SETTLE_S
            while time.monotonic() < end:
                mon.spin_once(0.05)
            why = set_parameters(mon.node, mon.spin_once, '/dynamics_node',
                                 unpause_values(mon.node, [t for t, *_ in SIM_TOPICS]), 60.0)
            if why:
                raise RuntimeError(why)
        _wait(lambda: mon.poll()[1] is not None, 60.0, 'the first /clock', children,
              step=lambda: None)
        t_first_clock = time.monotonic()
        if not composed:
            for p in pubs:
                mon.node.destroy_publisher(p)

        def wait_sim(t_ns):
            deadline = time.monotonic() + RUN_TIMEOUT_S
            while True:
                w, s = mon.poll(0.02)
                if s is not None and s >= t_ns:
                    if profile == 'instrument':
                        for c in children:
                            os.kill(c.pid, signal.SIGUSR1)
                    return w, s, cpu_snapshot(children)
                if time.monotonic() > deadline or not all(c.alive() for c in children):
                    raise RuntimeError(f'graph stalled at sim {s} ns:\n' +
                                       '\n'.join(c.tail(4) for c in children))
        w_a, s_a, c_a = wait_sim(warmup * PERIOD_NS)
        # The first /clock this process sees can come late (discovery): N cycles from there.
        w_b, s_b, c_b = wait_sim(s_a + cycles * PERIOD_NS)
        n = (s_b - s_a) // PERIOD_NS
        res = {'domain': domain, 'clock_window': {'cycles': n, 'cycle_s': (w_b - w_a) / n},
               'cpu_per_cycle': cpu_per_cycle(c_a, c_b, n),
               'startup_s': t_first_clock - t_launch}
        if profile == 'pyspy':
            res['profile'] = _profile(children, mon, profile_s, profile_rate, log_dir)
        time.sleep(0.2)          # let the SIGUSR1 snapshots be written
        # Shut down as quad-flight does: sim first, then planner/controller, the recorder last.
        for names in (['sim'], ['planner', 'controller'], ['recorder'], ['composed']):
            for c in children:
                if c.name in names:
                    c.stop()
        if profile == 'instrument':
            res['instrument'] = _instrument_result(instr_files, n)
        rec = _odom_timing(out, s_a, s_b) if out.exists() else {}
        if not rec:
            print(f'warning: no recorded odom_ned in the window of {tag}:\n'
                  + '\n'.join(c.tail(6) for c in children if c.name in ('recorder', 'composed')),
                  file=sys.stderr)
        res['recording'] = rec
        res['cycle_s'] = rec.get('cycle_s', res['clock_window']['cycle_s'])
        for k in ('cycle_median_s', 'cycle_p99_s', 'cycle_max_s'):
            res[k] = rec.get(k)
        return res
    finally:
        stop_all(children)
        mon.close()
        if out.exists():
            out.unlink()


def _instrument_result(files: dict, cycles: int) -> dict:
    """{process: {'main_cpu_us': per cycle, 'timer_ns': one timer call, 'functions':
    {key: {'us_per_cycle', 'calls_per_cycle', 'us_per_call'}}}} between the two snapshots."""
    out = {}
    for name, f in files.items():
        try:
            snaps = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
        except OSError:
            continue
        if len(snaps) < 2:
            continue
        a, b = snaps[0], snaps[1]
        fn = {}
        for k, (calls, ns) in b['stats'].items():
            if k.startswith('_'):
                continue
            c0, n0 = a['stats'].get(k, [0, 0])
            dc, dn = calls - c0, ns - n0
            if dc:
                fn[k] = {'us_per_cycle': dn / cycles / 1e3, 'calls_per_cycle': dc / cycles,
                         'us_per_call': dn / dc / 1e3}
        out[name] = {'main_cpu_us': (b['main_cpu_ns'] - a['main_cpu_ns']) / cycles / 1e3,
                     'timer_ns': b['stats'].get('_timer_call_ns', [0, 0])[1], 'functions': fn}
    return out


# ===========================================================================
# profiling (py-spy)
# ===========================================================================

_SKIP_FRAMES = ('spin_node', 'spin_once', 'run_node', 'main', '<module>', '_run_module_as_main',
                '_run_code', 'child_main', '_spin_until')


def _parse_raw(path: Path) -> tuple[int, dict, dict]:
    """py-spy raw (collapsed) output -> (samples, inclusive {func: n}, self {func: n}).
    A function is 'name (file)' (line numbers dropped)."""
    total, incl, own = 0, collections.Counter(), collections.Counter()
    for line in path.read_text(errors='replace').splitlines():
        stack, _, n = line.rpartition(' ')
        if not stack or not n.isdigit():
            continue
        n = int(n)
        total += n
        frames = []
        for fr in stack.split(';'):
            name, _, loc = fr.partition(' (')
            file = loc.rsplit(':', 1)[0] if loc else ''
            frames.append(f'{name} ({Path(file).name})' if file else name)
        for f in set(frames):
            incl[f] += n
        own[frames[-1]] += n
    return total, incl, own


def _profile(children, mon, duration_s, rate, log_dir) -> dict:
    spy = shutil.which('py-spy', path=str(VENV_BIN)) or shutil.which('py-spy')
    if spy is None:
        return {'error': 'py-spy not installed (pip install py-spy)'}
    procs, outs = [], {}
    c_a = cpu_snapshot(children)
    _, s_a = mon.poll(0.0)
    for c in children:
        o = log_dir / f'pyspy_{c.name}.txt'
        outs[c.name] = o
        procs.append(subprocess.Popen([spy, 'record', '--pid', str(c.pid), '--duration',
                                       str(max(1, round(duration_s))), '--rate', str(rate), '--format', 'raw',
                                       '--nonblocking', '--output', str(o)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      start_new_session=True))
    try:
        for p in procs:
            p.wait(duration_s + 30)
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    _, s_b = mon.poll(0.0)
    c_b = cpu_snapshot(children)
    n = max(1, (s_b - s_a) // PERIOD_NS)
    cpu = cpu_per_cycle(c_a, c_b, n)
    res = {'cycles': n, 'rate_hz': rate, 'duration_s': duration_s, 'processes': {}}
    for c in children:
        if not outs[c.name].exists():
            continue
        total, incl, own = _parse_raw(outs[c.name])
        if not total:
            continue
        main_us = cpu[c.name]['main_us']
        scale = main_us / total      # us per cycle per sample of this process's main thread
        top_incl = [(f, k * scale) for f, k in incl.most_common(60)
                    if f.split(' (')[0] not in _SKIP_FRAMES][:14]
        top_self = [(f, k * scale) for f, k in own.most_common(14)]
        res['processes'][c.name] = {'samples': total, 'cpu_per_cycle': cpu[c.name],
                                    'inclusive_us': top_incl, 'self_us': top_self,
                                    'all_inclusive_us': {f: k * scale for f, k in incl.items()}}
    return res


# ===========================================================================
# main
# ===========================================================================

CASES = [('floor2', False), ('floor4', False), ('floor4+', False), ('graph', False),
         ('floor4', True), ('floor4+', True), ('graph', True)]
#: floor node <-> graph node (the same place in the loop)
PAIRS = (('ping', 'sim'), ('pong', 'controller'), ('listen_odom', 'planner'),
         ('listen_raw', 'recorder'))


def _label(variant, composed):
    return f'{variant} {"composed" if composed else "processes"}'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--cycles', type=int, default=1000, help='timed cycles per run (default 1000)')
    ap.add_argument('--warmup', type=int, default=500, help='cycles before the window (default 500)')
    ap.add_argument('--no-profile', action='store_true', help='skip the instrumented runs')
    ap.add_argument('--pyspy', action='store_true', help='also profile the graph with py-spy')
    ap.add_argument('--profile-s', type=float, default=4.0, help='py-spy duration [s]')
    ap.add_argument('--child', help=argparse.SUPPRESS)
    ap.add_argument('--instrument', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return child_main(json.loads(a.child))
    if a.instrument:
        d = json.loads(a.instrument)
        return instrument_main(d['role'], d['argv'])
    info = machine_info(extra_packages=('rclpy', 'py-spy'))
    t_start = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix='bench_ros_loop_'))
    log_dir = work / 'logs'
    log_dir.mkdir()
    runs = {(v, c): [] for v, c in CASES}
    instr, pyspy = {}, {}
    try:
        for r in range(a.repeats):
            order = CASES if r % 2 == 0 else CASES[::-1]     # interleaved, alternating order
            for v, c in order:
                t0 = time.monotonic()
                if v == 'graph':
                    res = run_graph(c, a.warmup, a.cycles, log_dir, work)
                else:
                    res = run_floor(v, c, a.warmup, a.cycles, log_dir)
                res['run_wall_s'] = time.monotonic() - t0
                res['loadavg_1min'] = os.getloadavg()[0]
                runs[(v, c)].append(res)
                print(f'[{r + 1}/{a.repeats}] {_label(v, c)}: cycle {res["cycle_s"] * 1e6:.0f} us '
                      f'({res["run_wall_s"]:.1f} s)', file=sys.stderr)
        if not a.no_profile:
            for c in (False, True):
                k = 'composed' if c else 'processes'
                instr[k] = {'floor4': run_floor('floor4', c, a.warmup, a.cycles, log_dir,
                                                instrument=True),
                            'graph': run_graph(c, a.warmup, a.cycles, log_dir, work,
                                               profile='instrument')}
                print(f'instrumented {k}: done', file=sys.stderr)
        if a.pyspy:
            for c in (False, True):
                pyspy['composed' if c else 'processes'] = run_graph(
                    c, a.warmup, a.cycles, log_dir, work, profile='pyspy', profile_s=a.profile_s)
    except BaseException:
        print(f'logs kept in {log_dir}', file=sys.stderr)
        raise
    total_wall = time.monotonic() - t_start
    build_report(runs, instr, pyspy, a, info, total_wall)
    shutil.rmtree(work, ignore_errors=True)
    return 0


def _summ(runs, key='cycle_s'):
    return summarize([r[key] for r in runs])


def _sum_cpu(r, field):
    return sum(p[field] for p in r['cpu_per_cycle'].values())


def _decompose(instr_proc: dict) -> dict:
    """Main-thread CPU per cycle of one process split into executor (spin_once outside the
    callbacks: waiting, take, deserialization into Python messages, timers' dispatch),
    publish calls, node code (callbacks minus their publishes) [us per cycle]."""
    f = instr_proc['functions']
    spin = next((v['us_per_cycle'] for k, v in f.items() if k.startswith('executor:')), 0.0)
    cb = sum(v['us_per_cycle'] for k, v in f.items() if '(callback)' in k or '(timer)' in k)
    pub = sum(v['us_per_cycle'] for k, v in f.items() if ': publish ' in k)
    return {'main_cpu_us': instr_proc['main_cpu_us'], 'executor_us': spin - cb,
            'publish_us': pub, 'node_code_us': cb - pub}


def _split_composed(instr_proc: dict, roles) -> dict:
    """Per-role decomposition of a composed process (keys prefixed 'role: ' or the node's
    logger name for publishes); the executor part is not attributable and kept whole."""
    logger = {'sim': 'dynamics_node', 'controller': 'controller', 'planner': 'planner',
              'recorder': 'recorder', 'ping': 'ping', 'pong': 'pong', 'listen_odom': 'listen_odom',
              'listen_raw': 'listen_raw'}
    f = instr_proc['functions']
    out = {}
    for r in roles:
        cb = sum(v['us_per_cycle'] for k, v in f.items()
                 if k.startswith(f'{r}: ') and ('(callback)' in k or '(timer)' in k))
        pub = sum(v['us_per_cycle'] for k, v in f.items() if k.startswith(f'{logger[r]}: publish '))
        out[r] = {'publish_us': pub, 'node_code_us': cb - pub}
    return out


def build_report(runs, instr, pyspy, a, info, total_wall) -> None:
    res = {'machine': info, 'period_s': PERIOD_NS * 1e-9, 'cycles': a.cycles, 'warmup': a.warmup,
           'repeats': a.repeats, 'total_wall_s': total_wall, 'cases': {}, 'instrumented': instr,
           'pyspy': pyspy}
    for (v, c), rs in runs.items():
        res['cases'][_label(v, c)] = {'cycle_s': _summ(rs), 'runs': rs}
    rows, ratios = [], {}
    for comp in (False, True):
        floor_runs = runs[('floor4', comp)]
        floor = _summ(floor_runs)
        for v in ('floor2', 'floor4', 'floor4+', 'graph'):
            if (v, comp) not in runs:
                continue
            rs = runs[(v, comp)]
            s = _summ(rs)
            ratio = s['median'] / floor['median']
            # per-repeat ratios (same repeat = neighbouring in time = similar load)
            pr = [x['cycle_s'] / f['cycle_s'] for x, f in zip(rs, floor_runs)]
            ratios[_label(v, comp)] = {'median_ratio': ratio, 'per_repeat': pr}
            rtf = summarize([PERIOD_NS * 1e-9 / r['cycle_s'] for r in rs])
            med = statistics.median(r['cycle_median_s'] for r in rs)
            p99 = statistics.median(r['cycle_p99_s'] for r in rs)
            cpu = statistics.median(_sum_cpu(r, 'total_us') for r in rs)
            cpu_floor = statistics.median(_sum_cpu(r, 'total_us') for r in floor_runs)
            wait = statistics.median(_sum_cpu(r, 'main_wait_us') for r in rs)
            ratios[_label(v, comp)]['cpu_ratio'] = cpu / cpu_floor
            goal = ''
            if v == 'graph':
                goal = 'met' if ratio <= 1.5 else f'NOT met ({ratio:.2f}x)'
            rows.append([_label(v, comp), fmt_stats(s, '{:.0f}', 1e6),
                         f'{med * 1e6:.0f} / {p99 * 1e6:.0f}', fmt_stats(rtf, '{:.2f}'),
                         f'{ratio:.2f} ({min(pr):.2f}-{max(pr):.2f})', f'{cpu:.0f}',
                         f'{cpu / cpu_floor:.2f}', f'{wait:.0f}', goal])
    res['ratios'] = ratios
    agree = [abs(r['clock_window']['cycle_s'] / r['cycle_s'] - 1.0)
             for c in (False, True) for r in runs[('graph', c)] if r.get('recording')]
    res['table'] = rows
    write_json('ros_loop', res)
    loads = [r['loadavg_1min'] for rs in runs.values() for r in rs if r.get('loadavg_1min')]
    body = section_header('ROS closed loop vs the middleware floor (issue 8, benchmark 3)', info)
    body += (f'500 Hz control (2 ms of sim time per cycle), lockstep, crazyflie. {a.repeats} repeats '
             f'of every case, interleaved (order alternating), each a fresh set of processes in its '
             f'own ROS domain: {a.warmup} warm-up cycles, then {a.cycles} timed cycles. rclpy '
             'EventsExecutor through spin_once loops in every process. x floor4 = median cycle / '
             'median cycle of floor4 of the same kind (processes resp. composed); in brackets the '
             'per-repeat ratios. CPU = on-CPU time of all threads of all processes per cycle; '
             'CPU wait = main threads runnable but not running (other load on the machine). '
             f'Whole script: {total_wall:.0f} s wall; 1-minute load average during the runs '
             f'{min(loads):.1f}-{max(loads):.1f} on {info["cpu_count"]} cores.\n\n')
    body += md_table(['case', 'cycle [us] min / med / max', 'per-cycle median / p99 [us]',
                      'real-time factor', 'x floor4', 'CPU [us/cycle]', 'CPU x floor4',
                      'CPU wait [us/cycle]', 'goal <= 1.5x floor4'], rows) + '\n\n'
    body += _cases_text(max(agree) if agree else float('nan'))
    if instr:
        body += _instr_text(instr)
    if pyspy:
        body += _pyspy_text(pyspy)
    update_section('ros_loop', body)
    print('wrote bench/results/ros_loop.json and the ros_loop section', file=sys.stderr)


def _cases_text(agree: float) -> str:
    return ('- floor2: ping (sim side: Odometry `odom_ned`, STATE_QOS) -> pong (controller side: '
            'JointState `motor_speeds`, same stamp, COMMAND_QOS) -> ping; nothing else.\n'
            '- floor4: floor2 + a typed Odometry subscriber of `odom_ned` (the planner\'s place: it '
            'takes every odom_ned) + a raw subscriber of both topics with the recorder\'s QoS (the '
            'recorder\'s place): the same four processes as the graph, no node code. The goal\'s '
            'floor.\n'
            '- floor4+: floor4 with the ping also publishing the sim\'s other per-cycle messages '
            '(/clock, odom ENU, imu), recorded by the raw listener: the graph\'s messaging without '
            'node code.\n'
            '- graph: dynamics_node, planner_node (circle, 0.5 s horizons every 0.25 s), '
            'controller_node, recorder (use_sim_time, zstd), started as quad-flight starts them '
            '(sim last, its topics announced first); composed = `python -m quad_mission.composed`. '
            'Cycle time from the recording (odom_ned stamp vs publish_time) over the window found '
            f'on /clock; the /clock window\'s own cycle time agrees within {100 * agree:.1f} %.\n\n')


def _instr_text(instr) -> str:
    out = ['Where the time goes (one instrumented run each: every process\'s main thread, '
           'thread CPU time around the executor\'s spin_once, the callbacks, every publish and the '
           'node functions listed in `INSTRUMENT`; us of main-thread CPU per cycle; a timer pair '
           'costs ~0.3 us, so these runs are a few % slower). executor = spin_once minus the '
           'callbacks: waiting for and taking messages, deserialising them into Python objects, '
           'dispatch. Floor node -> graph node in the same place of the loop:', '']
    rows = []
    for kind in ('processes', 'composed'):
        d = instr.get(kind)
        if not d:
            continue
        fi, gi = d['floor4'].get('instrument', {}), d['graph'].get('instrument', {})
        if kind == 'processes':
            for fn, gn in PAIRS:
                if fn in fi and gn in gi:
                    a_, b_ = _decompose(fi[fn]), _decompose(gi[gn])
                    rows.append([kind, f'{fn} -> {gn}',
                                 f'{a_["main_cpu_us"]:.0f} -> {b_["main_cpu_us"]:.0f}',
                                 f'{a_["executor_us"]:.0f} -> {b_["executor_us"]:.0f}',
                                 f'{a_["publish_us"]:.0f} -> {b_["publish_us"]:.0f}',
                                 f'{a_["node_code_us"]:.0f} -> {b_["node_code_us"]:.0f}'])
        elif 'composed' in fi and 'composed' in gi:
            a_, b_ = _decompose(fi['composed']), _decompose(gi['composed'])
            rows.append([kind, 'whole process', f'{a_["main_cpu_us"]:.0f} -> {b_["main_cpu_us"]:.0f}',
                         f'{a_["executor_us"]:.0f} -> {b_["executor_us"]:.0f}',
                         f'{a_["publish_us"]:.0f} -> {b_["publish_us"]:.0f}',
                         f'{a_["node_code_us"]:.0f} -> {b_["node_code_us"]:.0f}'])
            sf = _split_composed(fi['composed'], [p[0] for p in PAIRS])
            sg = _split_composed(gi['composed'], [p[1] for p in PAIRS])
            for fn, gn in PAIRS:
                rows.append([kind, f'{fn} -> {gn}', '', '',
                             f'{sf[fn]["publish_us"]:.0f} -> {sg[gn]["publish_us"]:.0f}',
                             f'{sf[fn]["node_code_us"]:.0f} -> {sg[gn]["node_code_us"]:.0f}'])
        cyc = (f'{d["floor4"]["cycle_s"] * 1e6:.0f} -> {d["graph"]["cycle_s"] * 1e6:.0f}')
        rows.append([kind, 'cycle [us] (these runs)', cyc, '', '', ''])
    out.append(md_table(['kind', 'floor -> graph', 'main-thread CPU', 'executor', 'publish',
                         'node code'], rows))
    out.append('')
    out += _findings(instr)
    hot = []
    d = instr.get('composed') or instr.get('processes')
    src = 'composed'
    if d and 'composed' in d['graph'].get('instrument', {}):
        fns = d['graph']['instrument']['composed']['functions']
    else:
        src = 'processes'
        d = instr.get('processes')
        fns = {k: v for p in d['graph'].get('instrument', {}).values() for k, v in p['functions'].items()}
    procs_fns = {k: v for p in instr.get('processes', {}).get('graph', {}).get('instrument', {}).values()
                 for k, v in p['functions'].items()}
    for k, v in sorted(fns.items(), key=lambda kv: -kv[1]['us_per_cycle']):
        if k.startswith('executor:'):
            continue
        pv = procs_fns.get(k)
        hot.append([f'`{k}`', f'{v["us_per_cycle"]:.1f}', f'{v["calls_per_cycle"]:.3g}',
                    f'{v["us_per_call"]:.1f}',
                    '' if pv is None else f'{pv["us_per_cycle"]:.1f}'])
    out.append(f'Hot spots of the graph (instrumented, inclusive main-thread CPU; sorted by the '
               f'{src} run):')
    out.append('')
    out.append(md_table(['function', f'us/cycle ({src})', 'calls/cycle', 'us/call',
                         'us/cycle (processes)'], hot))
    out.append('')
    return '\n'.join(out) + '\n'


def _findings(instr) -> list:
    """The composed gap in numbers (one thread does everything there, so main-thread CPU
    per cycle is what the cycle costs on an idle core)."""
    d = instr.get('composed')
    if not d or 'composed' not in d['graph'].get('instrument', {}) \
            or 'composed' not in d['floor4'].get('instrument', {}):
        return []
    g, f = d['graph']['instrument']['composed'], d['floor4']['instrument']['composed']
    a, b = _decompose(f), _decompose(g)
    fn = g['functions']

    def u(key):
        return fn.get(key, {}).get('us_per_cycle', 0.0)

    def call_ms(key):
        return fn.get(key, {}).get('us_per_call', 0.0) / 1e3
    horizon = u('planner: _publish_horizon') + u('controller: _on_setpoint (callback)')
    sim_conv = (u('sim: encode odom_ned + odom') + u('sim: NED/FRD -> ENU/FLU')
                + u('sim: encode imu') + u('sim: specific_force_frd'))
    sim_pub = sum(v['us_per_cycle'] for k, v in fn.items() if k.startswith('dynamics_node: publish'))
    ctrl = u('controller: SE3Controller.update')
    rot = u('controller: RotorSpeedModel.estimate') + u('controller: RotorSpeedModel.commanded')
    rec = u('recorder: on_message (callback)')
    gap = b['main_cpu_us'] - a['main_cpu_us']
    return [
        f'Findings (composed, instrumented run: one thread runs everything, so its CPU per cycle '
        f'is the cycle\'s cost on an idle core): the graph costs {b["main_cpu_us"]:.0f} us of CPU '
        f'per cycle against {a["main_cpu_us"]:.0f} for floor4 (+{gap:.0f}): executor '
        f'+{b["executor_us"] - a["executor_us"]:.0f} (more and bigger messages taken and '
        f'deserialised), publish +{b["publish_us"] - a["publish_us"]:.0f}, node code '
        f'+{b["node_code_us"] - a["node_code_us"]:.0f}. Largest items per cycle:',
        f'- setpoint horizons: {horizon:.0f} us (planner `_publish_horizon` {call_ms("planner: _publish_horizon"):.1f} ms '
        f'per horizon: setpoints {call_ms("planner: PlanSchedule.horizon (setpoints)"):.1f} ms, message '
        f'building {call_ms("planner: encode setpoint horizon"):.1f} ms, publish '
        f'{call_ms("planner: publish /setpoint"):.1f} ms; controller decode '
        f'{call_ms("controller: _on_setpoint (callback)"):.1f} ms; every 125 cycles, plus their '
        'deserialisation in the executor), paid in bursts: the p99 cycle above.',
        f'- the sim\'s publishing: {sim_pub:.0f} us for 4 messages per cycle (floor4: '
        f'{a["publish_us"]:.0f} us for its 2 messages), and its message conversions '
        f'{sim_conv:.0f} us (the ENU frame map alone {u("sim: NED/FRD -> ENU/FLU"):.0f}).',
        f'- the controller: SE3Controller.update {ctrl:.0f} us, RotorSpeedModel (numpy on 4-vectors) '
        f'{rot:.0f} us, raw decode and encode {u("controller: decode odom_ned") + u("controller: encode motor_speeds"):.0f} us.',
        f'- physics: `advance` {u("sim: advance (physics, 2 RK4 steps)"):.0f} us; the recorder\'s '
        f'callbacks {rec:.0f} us ({fn.get("recorder: on_message (callback)", {}).get("calls_per_cycle", 0):.1f} '
        'messages per cycle).', '']


def _pyspy_text(pyspy) -> str:
    out = []
    for k, p in pyspy.items():
        pr = p.get('profile', {})
        if 'processes' not in pr:
            out.append(f'py-spy ({k}): {pr.get("error", "no data")}')
            continue
        out.append(f'py-spy, graph {k} (--nonblocking, {pr["rate_hz"]} Hz, {pr["duration_s"]:g} s, '
                   f'{pr["cycles"]} cycles): share of samples x main-thread CPU per cycle [us]:')
        for name, d in pr['processes'].items():
            items = ', '.join(f'`{f}` {u:.0f}' for f, u in d['inclusive_us'][:8])
            selfs = ', '.join(f'`{f}` {u:.0f}' for f, u in d['self_us'][:5])
            out.append(f'- {name}: inclusive {items}; self {selfs}.')
        out.append('')
    return '\n'.join(out) + '\n'


if __name__ == '__main__':
    sys.exit(main())
