#!/usr/bin/env python3
"""Benchmark of quad_sim.dynamics (a script, not a test).

Measures, for the Crazyflie with every model term on (rotor drag, body drag,
motor lag, ground, constant wind):
  * the cost of one 1 kHz RK4 step [us]: QuadDynamics.step (dataclass in/out),
    step_flat (flat list state) and simulate (per substep); min / median / max
    over repeats;
  * baselines in this script: a naive numpy implementation of the same RK4 step
    (3-vectors, np.cross, a rotation matrix per stage) and, if RotorPy is
    installed (pip install rotorpy, the 'bench' extra), RotorPy's
    Multirotor.step (scipy solve_ivp RK45 per step);
  * BatchDynamics throughput [vehicle-steps/s] at N = 1, 64, 1024;
  * whether the kernels run compiled (numba, quad_core.jit) and what the first step
    costs in a fresh process (numba import + loading the cached machine code;
    every case is warmed up before timing, so no compilation is timed).
Writes bench/results/dynamics.json, prints a table and regenerates the 'dynamics'
section of BENCHMARKS.md (bench/common.py).

Usage: .venv/bin/python bench/bench_dynamics.py [--repeats 9] [--steps 2000] [--quick] [--no-md]
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import (machine_info, md_table, section_header,  # noqa: E402
                          update_section, write_json)
from quad_core.constants import GRAVITY_MPS2  # noqa: E402
from quad_core.frames import quat_to_dcm  # noqa: E402
from quad_core.types import MotorCommand, VehicleState  # noqa: E402
from quad_core.vehicle import load_vehicle  # noqa: E402
from quad_sim.dynamics import (BatchDynamics, DynamicsConfig, QuadDynamics,  # noqa: E402
                               state_to_array)

DT = 1e-3

_FIRST_STEP = """
import time
t0 = time.perf_counter()
from quad_core.vehicle import load_vehicle
from quad_sim.dynamics import QuadDynamics
veh = load_vehicle('crazyflie')
t1 = time.perf_counter()
d = QuadDynamics(veh)
wh = veh.hover_rotor_speed_radps
d.step_flat([0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] + [wh] * 4,
            [wh] * 4, 1e-3)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def first_step_cost(repeats=3):
    """Fresh processes: [s] to import quad_sim.dynamics, and from there to the end of
    the first step (the kernels and numba load on the first QuadDynamics); min of
    repeats (run after this script has compiled, so the on-disk cache is warm)."""
    root = str(Path(__file__).resolve().parents[1])
    runs = []
    for _ in range(repeats):
        r = subprocess.run([sys.executable, '-c', _FIRST_STEP], capture_output=True, text=True,
                           cwd=root, env=dict(os.environ, PYTHONPATH=root), check=True)
        runs.append([float(v) for v in r.stdout.split()])
    return {'import_s': min(r[0] for r in runs), 'first_step_s': min(r[1] for r in runs)}


def timed(cases, repeats):
    """cases: {name: (fn, n)}; fn(n) makes n calls. Repeats run round-robin over the
    cases (so a load burst on the shared machine hits all of them alike); returns
    {name: per-call min / median / max [us]}."""
    per = {name: [] for name in cases}
    for _ in range(repeats):
        for name, (fn, n) in cases.items():
            t0 = time.perf_counter()
            fn(n)
            per[name].append((time.perf_counter() - t0) / n * 1e6)
    return {name: {'min_us': min(p), 'median_us': statistics.median(p), 'max_us': max(p)}
            for name, p in per.items()}


class NaiveNumpyRK4:
    """The same model written the obvious numpy way (baseline only)."""

    def __init__(self, veh, wind_ned):
        self.v = veh
        self.wind = np.asarray(wind_ned, float)
        self.P = np.array(veh.rotor_pos_frd_m)
        self.D = np.array([veh.k_d, veh.k_d, veh.k_z])
        self.tau = veh.motor_tau_s

    def f(self, x, w):
        veh = self.v
        v, q, om = x[3:6], x[6:10], x[10:13]
        R = quat_to_dcm(q / np.linalg.norm(q))
        v_rel = v - R.T @ self.wind
        F = np.zeros(3)
        M = np.zeros(3)
        for i in range(4):
            r = self.P[i]
            u = v_rel + np.cross(om, r)
            Fi = np.array([0.0, 0.0, -veh.k_f * w[i] ** 2]) - w[i] * self.D * u
            F += Fi
            M += np.cross(r, Fi)
            M[2] += veh.rotor_spin[i] * veh.k_m * w[i] ** 2
        F -= np.linalg.norm(v_rel) * veh.body_drag_frd * v_rel
        v_dot = F / veh.mass_kg + R.T @ np.array([0.0, 0.0, GRAVITY_MPS2]) - np.cross(om, v)
        J = veh.inertia_frd_kg_m2
        om_dot = veh.inertia_inv_frd @ (M - np.cross(om, J @ om))
        qw, qx, qy, qz = q
        p, qq, r_ = om
        q_dot = 0.5 * np.array([-qx * p - qy * qq - qz * r_, qw * p + qy * r_ - qz * qq,
                                qw * qq - qx * r_ + qz * p, qw * r_ + qx * qq - qy * p])
        return np.concatenate([R @ v, v_dot, q_dot, om_dot])

    def step(self, x, c, dt):
        c = np.clip(c, self.v.rotor_speed_min_radps, self.v.rotor_speed_max_radps)
        w0 = x[13:17]
        e = np.exp(-0.5 * dt / self.tau)
        wm, w1 = c + (w0 - c) * e, c + (w0 - c) * e * e
        y = x[:13]
        k1 = self.f(y, w0)
        k2 = self.f(y + 0.5 * dt * k1, wm)
        k3 = self.f(y + 0.5 * dt * k2, wm)
        k4 = self.f(y + dt * k3, w1)
        y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        y[6:10] /= np.linalg.norm(y[6:10])
        return np.concatenate([y, w1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeats', type=int, default=9)
    ap.add_argument('--steps', type=int, default=2000, help='steps per repeat (scalar)')
    ap.add_argument('--quick', action='store_true', help='fewer steps (smoke run)')
    ap.add_argument('--out', default=None,
                    help='JSON output (default bench/results/dynamics.json; '
                         'dynamics.quick.json with --quick)')
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
    a = ap.parse_args(argv)
    if a.out is None:
        a.out = str(Path(__file__).parent / 'results' /
                    ('dynamics.quick.json' if a.quick else 'dynamics.json'))
    if a.quick:             # a smoke run does not replace the section in BENCHMARKS.md
        a.no_md = True
    steps = 200 if a.quick else a.steps
    repeats = 3 if a.quick else a.repeats

    veh = load_vehicle('crazyflie')
    wind = (1.0, -0.5, 0.0)
    cfg = DynamicsConfig(wind_ned_mps=wind)
    wh = veh.hover_rotor_speed_radps
    s0 = VehicleState(np.array([0.0, 0.0, -5.0]), np.array([0.5, -0.2, 0.1]),
                      np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.1, -0.2, 0.05]),
                      np.full(4, wh))
    c_arr = np.array([1.02 * wh, 0.99 * wh, 1.01 * wh, 0.98 * wh])
    cmd = MotorCommand(c_arr)
    results = {'vehicle': veh.name, 'dt_s': DT, 'repeats': repeats, 'steps_per_repeat': steps,
               'machine': {**machine_info(), 'arch': platform.machine()},
               'scalar': {}, 'batch': {}}

    def run_step(n):
        d = QuadDynamics(veh, cfg)
        s = s0
        for _ in range(n):
            s = d.step(s, cmd, DT)

    def run_flat(n):
        d = QuadDynamics(veh, cfg)
        x = state_to_array(s0).tolist()
        c = c_arr.tolist()
        for _ in range(n):
            x = d.step_flat(x, c, DT)

    def run_simulate(n):
        QuadDynamics(veh, cfg).simulate(s0, cmd, n * DT, DT)

    naive = NaiveNumpyRK4(veh, wind)

    def run_naive(n):
        x = state_to_array(s0)
        for _ in range(n):
            x = naive.step(x, c_arr, DT)

    # The baseline integrates the same model: check it agrees before timing it.
    d = QuadDynamics(veh, DynamicsConfig(wind_ned_mps=wind, ground=False))
    x_ours = state_to_array(s0).tolist()
    x_naive = state_to_array(s0)
    for _ in range(200):
        x_ours = d.step_flat(x_ours, c_arr.tolist(), DT)
        x_naive = naive.step(x_naive, c_arr, DT)
    results['naive_vs_ours_max_abs_diff_200_steps'] = float(np.max(np.abs(x_naive - x_ours)))

    cases = {'QuadDynamics.step': (run_step, steps),
             'QuadDynamics.step_flat': (run_flat, steps),
             'QuadDynamics.simulate (per substep)': (run_simulate, steps),
             'baseline: naive numpy RK4': (run_naive, max(50, steps // 10))}
    try:
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
        rp = Multirotor(quad_params, aero=True, enable_ground=True)
        rp_state = {'x': np.array([0.0, 0.0, 5.0]), 'v': np.array([0.5, 0.2, -0.1]),
                    'q': np.array([0.0, 0.0, 0.0, 1.0]), 'w': np.array([0.1, 0.2, -0.05]),
                    'wind': np.array([-0.5, 1.0, 0.0]), 'rotor_speeds': np.full(4, wh)}
        ctrl = {'cmd_motor_speeds': c_arr}

        def run_rotorpy(n):
            s = dict(rp_state)
            for _ in range(n):
                s = rp.step(s, ctrl, DT)

        cases['baseline: RotorPy Multirotor.step (solve_ivp RK45)'] = (
            run_rotorpy, max(50, steps // 10))
        import rotorpy
        results['rotorpy'] = getattr(rotorpy, '__version__', 'installed')
    except ImportError:
        results['rotorpy'] = 'not installed'
    sc = results['scalar'] = timed(cases, repeats)
    # Ratios from the minima: the least disturbed runs on a shared machine.
    base = sc['QuadDynamics.step']['min_us']
    for k, v in sc.items():
        v['ratio_to_step'] = v['min_us'] / base

    rng = np.random.default_rng(0)
    BatchDynamics(veh, cfg).step(np.tile(state_to_array(s0), (2, 1)), np.full((2, 4), wh), DT)
    for N in (1, 64, 1024):
        b = BatchDynamics(veh, cfg)
        X = np.tile(state_to_array(s0), (N, 1))
        X[:, 0:3] += rng.normal(size=(N, 3))
        X[:, 2] = -5.0 - np.abs(X[:, 2])
        U = wh * rng.uniform(0.95, 1.05, (N, 4))
        n = max(20, (steps * 4) // N) if N > 1 else max(50, steps // 10)

        def run_batch(k, b=b, X=X, U=U):
            x = X
            for _ in range(k):
                x = b.step(x, U, DT)

        t = timed({'b': (run_batch, n)}, repeats)['b']
        results['batch'][str(N)] = {
            'step_min_us': t['min_us'], 'step_median_us': t['median_us'],
            'step_max_us': t['max_us'],
            'vehicle_steps_per_s_median': N / (t['median_us'] * 1e-6),
            'vehicle_steps_per_s_best': N / (t['min_us'] * 1e-6)}
    from quad_core.jit import JIT_ENABLED
    try:
        import numba
        numba_version = numba.__version__
    except ImportError:
        numba_version = 'not installed'
    results['jit'] = {'enabled': JIT_ENABLED, 'numba': numba_version, **first_step_cost()}
    flat_us = sc['QuadDynamics.step_flat']['median_us']
    results['scalar_vehicle_steps_per_s_step_flat'] = 1e6 / flat_us
    results['machine']['load_average_1min'] = os.getloadavg()[0]

    out = write_json('dynamics', results, a.out)

    print(f"quad_sim.dynamics benchmark ({veh.name}, dt = {DT * 1e3:g} ms, all terms on; "
          f"{repeats} repeats x {steps} steps)")
    print(f"{'per step':52s} {'min us':>9s} {'median':>9s} {'max':>9s} {'x step':>8s}"
          "  (x step: ratio of minima)")
    for k, v in sc.items():
        print(f"{k:52s} {v['min_us']:9.1f} {v['median_us']:9.1f} {v['max_us']:9.1f} "
              f"{v['ratio_to_step']:8.2f}")
    print(f"naive baseline agrees with step_flat to "
          f"{results['naive_vs_ours_max_abs_diff_200_steps']:.1e} after 200 steps")
    print(f"\n{'BatchDynamics N':>16s} {'us/step min':>12s} {'median':>9s} "
          f"{'vehicle-steps/s best':>21s} {'median':>9s}")
    for N, v in results['batch'].items():
        print(f"{N:>16s} {v['step_min_us']:12.1f} {v['step_median_us']:9.1f} "
              f"{v['vehicle_steps_per_s_best']:21.3g} {v['vehicle_steps_per_s_median']:9.3g}")
    f = sc['QuadDynamics.step_flat']
    print(f"{'scalar step_flat':>16s} {f['min_us']:12.1f} {f['median_us']:9.1f} "
          f"{1e6 / f['min_us']:21.3g} {1e6 / f['median_us']:9.3g}")
    j = results['jit']
    print(f"kernels compiled: {j['enabled']} (numba {j['numba']}); fresh process: import "
          f"{j['import_s']:.2f} s, first step {j['first_step_s']:.2f} s (cached machine code)")
    print(f"machine load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus")
    if not a.no_md:
        update_section('dynamics', render_markdown(results))
    print(f'\nwrote {out}' + ('' if a.no_md else ' and BENCHMARKS.md'))
    return 0


def render_markdown(results: dict) -> str:
    """The 'dynamics' section of BENCHMARKS.md from this script's results."""
    sc = results['scalar']
    lines = [section_header('quad_sim.dynamics step cost and BatchDynamics throughput',
                            results['machine']).rstrip('\n'), '',
             f"Crazyflie, every model term on (rotor drag, body drag, motor lag, ground, "
             f"constant wind), dt = {results['dt_s'] * 1e3:g} ms; {results['repeats']} "
             f"repeats (round-robin over the cases) of {results['steps_per_repeat']} steps "
             "(baselines: a tenth of that). Per-step cost, min / median / max; ratio = "
             "ratio of the minima to QuadDynamics.step.", '']
    lines.append(md_table(['per step', 'min [us]', 'median [us]', 'max [us]', 'x step'],
                          [[k, f"{v['min_us']:.1f}", f"{v['median_us']:.1f}",
                            f"{v['max_us']:.1f}", f"{v['ratio_to_step']:.2f}"]
                           for k, v in sc.items()]))
    lines += ['', 'The naive numpy baseline integrates the same model: it agrees with '
              f"step_flat to {results['naive_vs_ours_max_abs_diff_200_steps']:.1e} after "
              '200 steps.', '']
    j = results.get('jit')
    if j:
        how = (f"compiled (numba {j['numba']}, quad_core.jit; every case warmed up first, "
               'so no compilation is timed)' if j['enabled'] else
               'interpreted (numba missing or QUAD_FLIGHT_NO_JIT set)')
        lines += [f"Kernels (quad_sim._kernels): {how}. A fresh process imports "
                  f"quad_sim.dynamics in {j['import_s']:.2f} s and needs {j['first_step_s']:.2f} s "
                  'more for its first step (numba import and loading the cached machine code; '
                  'the first process after an install or a kernel change also compiles, a '
                  'few seconds once).', '']
    rows = [[N, f"{v['step_min_us']:.1f}", f"{v['step_median_us']:.1f}",
             f"{v['step_max_us']:.1f}", f"{v['vehicle_steps_per_s_best']:.3g}",
             f"{v['vehicle_steps_per_s_median']:.3g}"] for N, v in results['batch'].items()]
    f = sc['QuadDynamics.step_flat']
    rows.append(['scalar step_flat (1 vehicle)', f"{f['min_us']:.1f}", f"{f['median_us']:.1f}",
                 f"{f['max_us']:.1f}", f"{1e6 / f['min_us']:.3g}", f"{1e6 / f['median_us']:.3g}"])
    lines.append(md_table(['BatchDynamics N', 'step min [us]', 'median [us]', 'max [us]',
                           'vehicle-steps/s (best)', 'vehicle-steps/s (median)'], rows))
    lines.append('')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
