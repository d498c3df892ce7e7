"""Per-call cost of the pure cores on the hot path of a flight (no ROS).

Measures, best/median/max of interleaved repeats on this machine:
  * quad_planner.flatness.flat_to_setpoint without and with rotor drag,
    against its batch form flat_to_setpoints over a 250-point horizon, and a
    horizon as the planner node builds one (Plan.setpoints: 250 trajectory samples,
    then flat_to_setpoints);
  * trajectory sampling: Circle.sample (the full-loop reference of
    bench_sim_speed), MinSnapTrajectory.sample;
  * quad_control.se3.SE3Controller.update (the compiled kernel
    quad_control._kernels.update behind it), alone, with last_output read
    (ControlOutput built), and the kernel call alone (what the wrapper adds);
    quad_control.allocation.allocate;
  * quad_sim.dynamics.QuadDynamics.step (the dataclass boundary) and step_flat.
Baseline in the same run: one SE3Controller.update, so each row is also a ratio
to it (what the 500 Hz loop pays per control period).

--baseline-rev REV also times SE3Controller.update and the planner rows of git
revision REV (its quad_control and quad_planner packages, imported under other
names) in the same run, e.g. the commit before a change: before / after on the same
inputs and load. --only SUBSTRING (repeatable) runs the rows whose name contains one
of them (and the baseline), and only prints them.

Run: .venv/bin/python bench/bench_cores.py   (writes bench/results/cores.json and
the 'cores' section of BENCHMARKS.md)
"""
from __future__ import annotations

import argparse
import importlib
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (command_line, machine_info, md_table, section_header,  # noqa: E402
                    summarize, update_section, write_json)

from quad_control import _kernels  # noqa: E402
from quad_control.allocation import allocate  # noqa: E402
from quad_control.se3 import SE3Controller  # noqa: E402
from quad_core.types import MotorCommand, VehicleState  # noqa: E402
from quad_core.vehicle import load_vehicle  # noqa: E402
from quad_planner import flatness, minsnap, trajectories  # noqa: E402
from quad_planner.flatness import flat_to_setpoint  # noqa: E402
from quad_planner.trajectories import Figure8  # noqa: E402
from quad_sim.dynamics import DynamicsConfig, QuadDynamics, state_to_array  # noqa: E402


def package_at(rev: str, package: str):
    """Package ``package`` of git revision ``rev``: its *.py (not the ROS node) copied
    to a temporary package <package>_rev, imports renamed; returns its name."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def git(*args):
        return subprocess.run(['git', *args], cwd=root, check=True, capture_output=True,
                              text=True).stdout

    name_rev = f'{package}_rev'
    pkg = os.path.join(tempfile.mkdtemp(prefix='bench_cores_'), name_rev)
    os.makedirs(pkg)
    for path in git('ls-tree', '--name-only', rev, f'{package}/').split():
        name = os.path.basename(path)
        if not name.endswith('.py') or name == 'node.py':
            continue
        src = re.sub(rf'\b{package}\b', name_rev, git('show', f'{rev}:{path}'))
        with open(os.path.join(pkg, name), 'w', encoding='utf-8') as f:
            f.write(src)
    sys.path.insert(0, os.path.dirname(pkg))
    return name_rev


def controller_at(rev: str):
    """SE3Controller class of git revision ``rev`` (quad_control_rev)."""
    return importlib.import_module(f'{package_at(rev, "quad_control")}.se3').SE3Controller


def planner_at(rev: str):
    """(flatness, trajectories, minsnap) modules of git revision ``rev``
    (quad_planner_rev)."""
    name = package_at(rev, 'quad_planner')
    return tuple(importlib.import_module(f'{name}.{m}')
                 for m in ('flatness', 'trajectories', 'minsnap'))


# Waypoints of the aggressive minimum-snap reference of test_flatness.
_W_AGGR = np.array([[0, 0, -1], [1.5, 1.0, -1.6], [3.0, 0, -1], [1.5, -1.0, -0.5], [0, 0, -1.0]])


def planner_cases(F, T, M, cf, samples, suffix=''):
    """Rows of the planner's cores: flatness single and batched, trajectory sampling,
    a planner horizon (modules F = flatness, T = trajectories, M = minsnap of one
    revision; samples from the current trajectories, equal in every revision)."""
    circle = T.Circle((0.0, 0.0, -1.0), 1.0, speed_mps=1.0)
    ms = M.MinSnapTrajectory(_W_AGGR, [1.25] * 4, yaw=[0.0, 1.0, 2.0, 1.0, 0.0])
    ts = [0.37 + 0.002 * k for k in range(len(samples))]
    return {
        f'flat_to_setpoint, no drag{suffix}': lambda: [F.flat_to_setpoint(s, cf) for s in samples],
        f'flat_to_setpoint, rotor drag{suffix}':
            lambda: [F.flat_to_setpoint(s, cf, True) for s in samples],
        f'flat_to_setpoints (250-point batch), no drag, per point{suffix}':
            lambda: F.flat_to_setpoints(samples, cf),
        f'flat_to_setpoints (250-point batch), rotor drag, per point{suffix}':
            lambda: F.flat_to_setpoints(samples, cf, True),
        f'Circle.sample{suffix}': lambda: [circle.sample(t) for t in ts],
        f'MinSnapTrajectory.sample{suffix}': lambda: [ms.sample(t) for t in ts],
        f'horizon as Plan.setpoints: 250 x MinSnapTrajectory.sample + flat_to_setpoints(drag), '
        f'per point{suffix}': lambda: F.flat_to_setpoints([ms.sample(t) for t in ts], cf, True),
    }


def per_call_us(fn, n_calls: int) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) / n_calls * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
    ap.add_argument('--baseline-rev', metavar='REV',
                    help='also time SE3Controller.update and the planner rows of this git '
                         'revision, in the same run')
    ap.add_argument('--only', metavar='SUBSTRING', action='append',
                    help='run only the rows whose name contains SUBSTRING (repeatable; the '
                         'baseline row always runs); print, write nothing')
    a = ap.parse_args(argv)

    cf = load_vehicle('crazyflie')
    traj = Figure8((0.0, 0.0, -1.0), 1.0, 0.5, 1.0)
    ts = np.linspace(0.0, 10.0, 250)
    samples = [traj.sample(float(t)) for t in ts]
    sps = [flat_to_setpoint(s, cf, True) for s in samples]
    ctrl = SE3Controller(cf)
    dyn = QuadDynamics(cf, DynamicsConfig())
    hover = cf.hover_rotor_speed_radps
    st = VehicleState.at_rest((0.0, 0.0, -1.0), rotor_speeds_radps=(hover,) * 4)
    cmd = MotorCommand(np.full(4, hover))
    flat = list(state_to_array(st))
    n = len(samples)

    def ctrl_loop_of(c, read_output=False):
        def loop():
            for k, sp in enumerate(sps):
                c.update(k * 0.002, st, sp)
                if read_output:
                    c.last_output
        return loop

    ctrl_loop = ctrl_loop_of(ctrl)
    # The kernel alone, on the same inputs (its own memory, so the controller's
    # integrator and counters are not disturbed).
    c_k = SE3Controller(cf)
    k_raw = [(st.p_ned_m, st.v_frd_mps, st.q_ned_frd, st.omega_frd_radps,
              st.rotor_speeds_radps, sp.flat.p_ned_m, sp.flat.v_ned_mps, sp.flat.a_ned_mps2,
              sp.q_ned_frd_des, sp.omega_frd_des_radps, sp.alpha_frd_des_radps2,
              sp.rotor_speeds_radps, sp.thrust_n) for sp in sps]
    k_out = np.empty(_kernels.N_OUT)

    def kernel_loop():
        for k, r in enumerate(k_raw):
            _kernels.update(k * 0.002, r[12], *r[:12], *c_k._kargs, k_out)

    wrenches = [np.array([sp.thrust_n, *sp.torque_frd_nm]) for sp in sps]

    def dyn_loop():
        s = st
        for _ in range(n):
            s = dyn.step(s, cmd, 1e-3)

    def dyn_flat_loop():
        s = flat
        c = [hover] * 4
        for _ in range(n):
            s = dyn.step_flat(s, c, 1e-3)

    cases = {
        'SE3Controller.update (baseline)': ctrl_loop,
        'SE3Controller.update + last_output': ctrl_loop_of(SE3Controller(cf), True),
        'quad_control._kernels.update (the kernel call alone)': kernel_loop,
        'allocation.allocate': lambda: [allocate(cf, W) for W in wrenches],
        **planner_cases(flatness, trajectories, minsnap, cf, samples),
        'QuadDynamics.step (1 ms RK4)': dyn_loop,
        'QuadDynamics.step_flat (1 ms RK4)': dyn_flat_loop,
    }
    if a.baseline_rev:
        old = controller_at(a.baseline_rev)
        cases[f'SE3Controller.update at {a.baseline_rev}'] = ctrl_loop_of(old(cf))
        cases[f'SE3Controller.update + last_output at {a.baseline_rev}'] = \
            ctrl_loop_of(old(cf), True)
        cases.update(planner_cases(*planner_at(a.baseline_rev), cf, samples,
                                   f' at {a.baseline_rev}'))
    if a.only:
        cases = {k: fn for k, fn in cases.items()
                 if k == 'SE3Controller.update (baseline)' or any(x in k for x in a.only)}
    for fn in cases.values():           # warm up (first calls, caches)
        fn()
    runs = {k: [] for k in cases}
    for _ in range(a.repeats):          # interleaved, so load hits every case alike
        for k, fn in cases.items():
            runs[k].append(per_call_us(fn, n))
    stats = {k: summarize(v) for k, v in runs.items()}
    base = stats['SE3Controller.update (baseline)']['min']
    rows = [[k, f"{s['min']:.1f}", f"{s['median']:.1f}", f"{s['max']:.1f}", f"{s['min'] / base:.2f}"]
            for k, s in stats.items()]
    info = machine_info()
    if not a.only:
        write_json('cores', {'info': info, 'command': command_line(), 'us_per_call': stats})
    body = (section_header('Core per-call cost (no ROS)', info, command_line())
            + md_table(['call', 'min us', 'median us', 'max us', 'ratio to update (min)'], rows,
                       align='lrrrr'))
    print(body)
    if not (a.no_md or a.only):
        update_section('cores', body)
    return 0


if __name__ == '__main__':
    sys.exit(main())
