#!/usr/bin/env python3
"""dynamics_node in wall time: the CPU of a waiting simulator and the real-time factor it
keeps in realtime mode (a script, not a test; these were timed assertions in
test/test_dynamics_node.py, which now checks the behaviour only).

Each measurement states a ratio against a baseline measured in the same run, repeats
interleaved (so a change of the shared machine's load hits both alike):

* wait: dynamics_node started with no motor_speeds publisher waits (lockstep, nothing
  to answer) with its 20 Hz wall-clock watchdog. CPU (on-CPU time of all its threads,
  from /proc/<pid>/task/*/schedstat) over a window of wall time, as a fraction of it. Baseline: a
  bare node spun by the same loop (quad_ros.common.run_node: EventsExecutor, spin_once)
  with an empty 20 Hz steady-clock timer. The former test's limit was CPU < 0.1 x wall.
* realtime: dynamics_node in realtime mode at real_time_factor f, commanded once
  (failsafe_timeout_s large, so it steps on that command). Achieved factor = sim time
  advanced / wall time, both from its /clock messages (header stamp, and the source
  timestamp of the publication: the simulator's own clock, so no delivery delay
  enters), over a window after a warm-up; reported as achieved / f. Baseline: a bare
  node with a steady-clock timer at the same period that only publishes the /clock
  bytes (quad_ros.cdr), i.e. what the executor's timer alone keeps. The former test's
  band was 0.3 < achieved / f < 1.05.

Usage: .venv/bin/python bench/bench_sim_node.py [--repeats 3] [--window 4] [--factors 1,2,5]
Writes bench/results/sim_node.json and the 'sim_node' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_ros_loop import Child, _wait, open_monitor, ros_env, thread_cpu_ns  # noqa: E402
from bench.common import (fmt_stats, machine_info, md_table, section_header,  # noqa: E402
                          summarize, update_section, write_json)

NAME = 'sim_node'
NS = 1_000_000_000
PERIOD_NS = 2_000_000           # dynamics_node's default control period (500 Hz)
VENV_BIN = Path(sys.executable).parent
START_TIMEOUT_S = 90.0


# ---------------------------------------------------------------------------
# child side: the baselines (python bench/bench_sim_node.py --child idle|clock f)
# ---------------------------------------------------------------------------

def child_main(kind: str, factor: float) -> int:
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock as ClockMsg

    from quad_ros import cdr
    from quad_ros.common import run_node
    from quad_ros.qos import CLOCK_PUB_QOS

    class Idle(Node):
        """What a waiting simulator needs at least: a node and a 20 Hz steady timer."""

        def __init__(self):
            super().__init__('baseline_idle')
            self.create_timer(0.05, lambda: None, clock=Clock(clock_type=ClockType.STEADY_TIME))
            self.get_logger().info('baseline ready')

    class Ticker(Node):
        """A steady timer at the realtime step period publishing only /clock."""

        def __init__(self):
            super().__init__('baseline_clock')
            self.t = 0
            self.pub = self.create_publisher(ClockMsg, '/clock', CLOCK_PUB_QOS)
            self.create_timer(PERIOD_NS * 1e-9 / factor, self.tick,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
            self.get_logger().info('baseline ready')

        def tick(self):
            self.t += PERIOD_NS
            self.pub.publish(cdr.clock_bytes(self.t))

    return run_node(Idle if kind == 'idle' else Ticker, [sys.argv[0]], prog=f'baseline_{kind}')


# ---------------------------------------------------------------------------
# parent side
# ---------------------------------------------------------------------------

def cpu_s(pid: int) -> float:
    """On-CPU time of a process [s], all its threads (/proc/<pid>/task/*/schedstat: ns
    resolution; /proc/<pid>/stat counts 10 ms ticks, too coarse for a waiting node)."""
    main, other, _ = thread_cpu_ns(pid)
    return (main + other) * 1e-9


def _log_has(child: Child, text: str) -> bool:
    try:
        return text in Path(child.log.name).read_text(errors='replace')
    except OSError:
        return False


def _start(name: str, argv: list, domain: int, log_dir: Path, ready: str) -> Child:
    env = ros_env(domain)
    env['QUAD_FLIGHT_EXECUTOR'] = 'events'
    c = Child(name, argv, env, log_dir)
    _wait(lambda: _log_has(c, ready), START_TIMEOUT_S, f'{name}: {ready!r}', [c])
    return c


def wait_cpu(which: str, window_s: float, log_dir: Path) -> float:
    """CPU / wall of a waiting simulator ('sim') or the idle baseline over window_s."""
    domain, mon = open_monitor()
    mon.close()
    if which == 'sim':
        c = _start('sim_wait', [str(VENV_BIN / 'dynamics_node')], domain, log_dir,
                   'waiting for a /motor_speeds publisher')
    else:
        c = _start('baseline_idle', [sys.executable, __file__, '--child', 'idle', '1'], domain,
                   log_dir, 'baseline ready')
    try:
        time.sleep(0.5)                           # past the start-up work
        c0, w0 = cpu_s(c.pid), time.monotonic()
        time.sleep(window_s)
        return (cpu_s(c.pid) - c0) / (time.monotonic() - w0)
    finally:
        c.stop()


class ClockWatch:
    """This script's /clock reader with publication info (best effort, depth 1: only the
    newest sample is taken, at the window's ends)."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock

        from quad_ros.qos import CLOCK_SUB_QOS
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node('bench_clock_watch', context=self.ctx,
                                      enable_rosout=False, start_parameter_services=False)
        self.latest = None            # (sim stamp ns, source timestamp ns)
        self.node.create_subscription(Clock, '/clock', self._on, CLOCK_SUB_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def _on(self, msg, info):
        self.latest = (msg.clock.sec * NS + msg.clock.nanosec, info['source_timestamp'])

    def newest(self, timeout_s: float = 10.0):
        """The newest /clock sample published from now on."""
        self.latest = None
        end = time.monotonic() + timeout_s
        while self.latest is None and time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)
        if self.latest is None:
            raise RuntimeError('no /clock')
        return self.latest

    def close(self):
        import rclpy
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def realtime_ratio(which: str, factor: float, window_s: float, log_dir: Path) -> float:
    """Achieved real-time factor / configured factor of the simulator ('sim') or the
    /clock ticker baseline over window_s, after 1 s of warm-up."""
    domain, mon = open_monitor()
    mon.close()
    if which == 'sim':
        c = _start(f'sim_rt{factor:g}', [str(VENV_BIN / 'dynamics_node'), '--ros-args',
                                         '-p', 'mode:=realtime',
                                         '-p', f'real_time_factor:={factor}',
                                         '-p', 'initial_z_ned_m:=-1.0',
                                         '-p', 'failsafe_timeout_s:=3600.0'],
                   domain, log_dir, 'waiting for the first motor_speeds command')
    else:
        c = _start(f'baseline_clock{factor:g}', [sys.executable, __file__, '--child', 'clock',
                                                 str(factor)], domain, log_dir, 'baseline ready')
    watch = ClockWatch(domain)
    pub = None
    try:
        if which == 'sim':
            import numpy as np
            from sensor_msgs.msg import JointState

            from quad_core.types import MotorCommand
            from quad_core.vehicle import load_vehicle
            from quad_ros import conversions as conv
            from quad_ros.qos import COMMAND_QOS
            w = load_vehicle('crazyflie').hover_rotor_speed_radps
            pub = watch.node.create_publisher(JointState, 'motor_speeds', COMMAND_QOS)
            _wait(lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S, 'the simulator',
                  [c], step=lambda: watch.ex.spin_once(timeout_sec=0.05))
            pub.publish(conv.motor_command_to_joint_state(MotorCommand(np.full(4, w)), 0))
            _wait(lambda: _log_has(c, 'first command'), START_TIMEOUT_S, 'the first step', [c])
        watch.newest(START_TIMEOUT_S)
        time.sleep(1.0)                           # warm-up
        s0, w0 = watch.newest()
        time.sleep(window_s)
        s1, w1 = watch.newest()
        return (s1 - s0) / (w1 - w0) / factor
    finally:
        watch.close()
        c.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--window', type=float, default=4.0, help='measured wall time [s]')
    ap.add_argument('--factors', default='1,2,5', help='real_time_factor values')
    ap.add_argument('--child', nargs=2, metavar=('KIND', 'FACTOR'), help=argparse.SUPPRESS)
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
    a = ap.parse_args(argv)
    if a.child:
        return child_main(a.child[0], float(a.child[1]))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    factors = [float(x) for x in a.factors.split(',')]
    info = machine_info()
    log_dir = Path(tempfile.mkdtemp(prefix='bench_sim_node_'))
    t_start = time.perf_counter()

    wait = {'sim': [], 'baseline': []}
    rt = {f: {'sim': [], 'baseline': []} for f in factors}
    for i in range(a.repeats):
        for which in ('sim', 'baseline'):
            wait[which].append(wait_cpu(which, a.window, log_dir))
            print(f'repeat {i + 1}: wait {which}: CPU {wait[which][-1]:.4f} x wall', flush=True)
        for f in factors:
            for which in ('sim', 'baseline'):
                rt[f][which].append(realtime_ratio(which, f, a.window, log_dir))
                print(f'repeat {i + 1}: realtime {f:g}x {which}: achieved / asked '
                      f'{rt[f][which][-1]:.4f}', flush=True)

    res = {'machine': info, 'repeats': a.repeats, 'window_s': a.window, 'factors': factors,
           'logs': str(log_dir),
           'wait_cpu_per_wall': {k: summarize(v) for k, v in wait.items()},
           'realtime_achieved_per_asked': {f'{f:g}': {k: summarize(v) for k, v in d.items()}
                                           for f, d in rt.items()}}
    ws, wb = res['wait_cpu_per_wall']['sim'], res['wait_cpu_per_wall']['baseline']
    res['wait_cpu_sim_over_baseline'] = ws['median'] / wb['median'] if wb['median'] else None
    for f in factors:
        d = res['realtime_achieved_per_asked'][f'{f:g}']
        d['sim_over_baseline'] = d['sim']['median'] / d['baseline']['median']
    res['runtime_s'] = time.perf_counter() - t_start
    out = write_json(NAME, res)

    rows = [['waiting simulator (no commander): CPU / wall', fmt_stats(ws, '{:.4f}'),
             fmt_stats(wb, '{:.4f}'),
             f"{res['wait_cpu_sim_over_baseline']:.2f}" if res['wait_cpu_sim_over_baseline']
             is not None else 'n/a', 'CPU < 0.1 x wall: ' + ('met' if ws['max'] < 0.1 else 'NOT met')]]
    for f in factors:
        d = res['realtime_achieved_per_asked'][f'{f:g}']
        rows.append([f'realtime at {f:g}x: achieved / asked factor',
                     fmt_stats(d['sim'], '{:.3f}'), fmt_stats(d['baseline'], '{:.3f}'),
                     f"{d['sim_over_baseline']:.3f}",
                     '0.3 < ratio < 1.05: ' + ('met' if 0.3 < d['sim']['min']
                                               and d['sim']['max'] < 1.05 else 'NOT met')])
    body = section_header('dynamics_node in wall time: waiting CPU and real-time factor', info)
    body += (f'{a.repeats} repeats (interleaved with the baselines), {a.window:g} s windows '
             'of wall time. Waiting: CPU (on-CPU time of all threads) per wall second of '
             'dynamics_node with no commander; baseline: a bare node with an empty 20 Hz '
             'steady timer, spun the same way (quad_ros.common.run_node). Realtime: sim '
             'time advanced per wall second from the simulator\'s /clock (stamp and source '
             'timestamp of the publication), divided by the configured real_time_factor, '
             'after 1 s of warm-up, commanded once; baseline: a bare node whose steady timer '
             'at the same period only publishes /clock. min / median / max over the '
             'repeats; ratio = median of the simulator / median of the baseline. The last '
             'column is the limit the test suite used to assert (timed tests moved here).'
             '\n\n')
    body += md_table(['measurement', 'dynamics_node', 'baseline', 'ratio', 'former test limit'],
                     rows, align='lrrrl')
    body += '\n'
    if not a.no_md:
        update_section(NAME, body)
    print(body)
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
