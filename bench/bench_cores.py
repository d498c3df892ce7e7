"""Per-call cost of the pure cores on the hot path of a flight (no ROS).

Measures, best/median/max of interleaved repeats on this machine:
  * quad_planner.flatness.flat_to_setpoint without and with rotor drag,
    against its batch form flat_to_setpoints over a 250-point horizon;
  * quad_control.se3.SE3Controller.update;
  * quad_sim.dynamics.QuadDynamics.step (the dataclass boundary) and step_flat.
Baseline in the same run: one SE3Controller.update, so each row is also a ratio
to it (what the 500 Hz loop pays per control period).

Run: .venv/bin/python bench/bench_cores.py   (writes bench/results/cores.json and
the 'cores' section of BENCHMARKS.md)
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (command_line, machine_info, md_table, section_header,  # noqa: E402
                    summarize, update_section, write_json)

from quad_control.se3 import SE3Controller  # noqa: E402
from quad_core.types import MotorCommand, VehicleState  # noqa: E402
from quad_core.vehicle import load_vehicle  # noqa: E402
from quad_planner.flatness import flat_to_setpoint, flat_to_setpoints  # noqa: E402
from quad_planner.trajectories import Figure8  # noqa: E402
from quad_sim.dynamics import DynamicsConfig, QuadDynamics, state_to_array  # noqa: E402


def per_call_us(fn, n_calls: int) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) / n_calls * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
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

    def ctrl_loop():
        for k, sp in enumerate(sps):
            ctrl.update(k * 0.002, st, sp)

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
        'flat_to_setpoint, no drag': lambda: [flat_to_setpoint(s, cf) for s in samples],
        'flat_to_setpoint, rotor drag': lambda: [flat_to_setpoint(s, cf, True) for s in samples],
        'flat_to_setpoints (250-point batch), rotor drag, per point':
            lambda: flat_to_setpoints(samples, cf, True),
        'QuadDynamics.step (1 ms RK4)': dyn_loop,
        'QuadDynamics.step_flat (1 ms RK4)': dyn_flat_loop,
    }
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
