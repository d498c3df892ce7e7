"""Per-call cost of the pure cores on the hot path of a flight (no ROS).

Measures, best/median/max of interleaved repeats on this machine:
  * quad_planner.flatness.flat_to_setpoint without and with rotor drag,
    against its batch form flat_to_setpoints over a 250-point horizon;
  * quad_control.se3.SE3Controller.update (the compiled kernel
    quad_control._kernels.update behind it), alone, with last_output read
    (ControlOutput built), and the kernel call alone (what the wrapper adds);
    quad_control.allocation.allocate;
  * quad_sim.dynamics.QuadDynamics.step (the dataclass boundary) and step_flat.
Baseline in the same run: one SE3Controller.update, so each row is also a ratio
to it (what the 500 Hz loop pays per control period).

--baseline-rev REV also times SE3Controller.update of git revision REV (its
quad_control package, imported under another name) in the same run, e.g. the
commit before a controller change: before / after on the same inputs and load.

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
from quad_planner.flatness import flat_to_setpoint, flat_to_setpoints  # noqa: E402
from quad_planner.trajectories import Figure8  # noqa: E402
from quad_sim.dynamics import DynamicsConfig, QuadDynamics, state_to_array  # noqa: E402


def controller_at(rev: str):
    """SE3Controller class of git revision ``rev``: its quad_control/*.py (not the ROS
    node) copied to a temporary package quad_control_rev, imports renamed."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def git(*args):
        return subprocess.run(['git', *args], cwd=root, check=True, capture_output=True,
                              text=True).stdout

    pkg = os.path.join(tempfile.mkdtemp(prefix='bench_cores_'), 'quad_control_rev')
    os.makedirs(pkg)
    for path in git('ls-tree', '--name-only', rev, 'quad_control/').split():
        name = os.path.basename(path)
        if not name.endswith('.py') or name == 'node.py':
            continue
        src = re.sub(r'\bquad_control\b', 'quad_control_rev', git('show', f'{rev}:{path}'))
        with open(os.path.join(pkg, name), 'w', encoding='utf-8') as f:
            f.write(src)
    sys.path.insert(0, os.path.dirname(pkg))
    return importlib.import_module('quad_control_rev.se3').SE3Controller


def per_call_us(fn, n_calls: int) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) / n_calls * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
    ap.add_argument('--baseline-rev', metavar='REV',
                    help='also time SE3Controller.update of this git revision, in the same run')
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
        'flat_to_setpoint, no drag': lambda: [flat_to_setpoint(s, cf) for s in samples],
        'flat_to_setpoint, rotor drag': lambda: [flat_to_setpoint(s, cf, True) for s in samples],
        'flat_to_setpoints (250-point batch), rotor drag, per point':
            lambda: flat_to_setpoints(samples, cf, True),
        'QuadDynamics.step (1 ms RK4)': dyn_loop,
        'QuadDynamics.step_flat (1 ms RK4)': dyn_flat_loop,
    }
    if a.baseline_rev:
        old = controller_at(a.baseline_rev)
        cases[f'SE3Controller.update at {a.baseline_rev}'] = ctrl_loop_of(old(cf))
        cases[f'SE3Controller.update + last_output at {a.baseline_rev}'] = \
            ctrl_loop_of(old(cf), True)
    runs = {k: [] for k in cases}
    for _ in range(a.repeats):          # interleaved, so load hits every case alike
        for k, fn in cases.items():
            runs[k].append(per_call_us(fn, n))
    stats = {k: summarize(v) for k, v in runs.items()}
    base = stats['SE3Controller.update (baseline)']['min']
    rows = [[k, f"{s['min']:.1f}", f"{s['median']:.1f}", f"{s['max']:.1f}", f"{s['min'] / base:.2f}"]
            for k, s in stats.items()]
    info = machine_info()
    write_json('cores', {'info': info, 'command': command_line(), 'us_per_call': stats})
    body = (section_header('Core per-call cost (no ROS)', info, command_line())
            + md_table(['call', 'min us', 'median us', 'max us', 'ratio to update (min)'], rows,
                       align='lrrrr'))
    print(body)
    if not a.no_md:
        update_section('cores', body)
    return 0


if __name__ == '__main__':
    sys.exit(main())
