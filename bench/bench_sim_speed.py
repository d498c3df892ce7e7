#!/usr/bin/env python3
"""Benchmark 2 of issue 8: closed-loop simulation speed against RotorPy 3.0 (a script,
not a test).

Wall time per simulated second of closed-loop flight (reference + controller +
dynamics, no ROS), Crazyflie, circle r = 1 m at 1 m/s, rotor drag on:

  * RotorPy's bare loop at dt = 0.01 s: ThreeDCircularTraj.update + SE3Control.update
    + Multirotor.step (scipy solve_ivp RK45, default tolerances), i.e. what
    rotorpy.simulate does per step without sensors, estimator and world;
  * this project at 1 kHz physics / 500 Hz control: Circle.sample +
    flat_to_setpoint(drag=True) + SE3Controller.update every 2 ms and
    QuadDynamics.simulate (two 1 ms RK4 steps), the full loop; and the same loop
    with the setpoints computed beforehand (controller + dynamics only, as when a
    planner publishes them).
Each is repeated; min / median / max of the wall time per simulated second, and a
per-part breakdown of the median run. Goal (issue 8): at least 10x faster per
simulated second than RotorPy while stepping 10x finer.

Accuracy against a tight reference (one run each, deterministic), 10 s flights:
  * RotorPy: the same loop with Multirotor integrator_kwargs DOP853, rtol 1e-10,
    atol 1e-12 (solve_ivp's step is adaptive, so "10x finer" means tight tolerances);
  * this project: the same loop with 0.1 ms RK4 steps (10x finer, same 500 Hz control).
Reported: RMS and max deviation of the position from its own reference run.

A cProfile run of our full loop shows where the time goes (top functions).
BatchDynamics throughput (vehicle-steps/s at N = 1, 64, 1024) is measured by
bench/bench_dynamics.py (section 'dynamics'); this script quotes its JSON.

Usage: .venv/bin/python bench/bench_sim_speed.py [--repeats 5] [--sim-seconds 3] [--quick]
Writes bench/results/sim_speed.json and the 'sim_speed' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_rotorpy import (RotorPyAdapter, import_rotorpy, level_start,  # noqa: E402
                                 make_trajectory, rotorpy_native_trajectory)
from bench.common import (RESULTS_DIR, fmt_stats, machine_info, md_table,  # noqa: E402
                          section_header, summarize, update_section, write_json)
from quad_core.constants import GRAVITY_MPS2  # noqa: E402
from quad_core.vehicle import load_vehicle  # noqa: E402
from quad_control.se3 import SE3Controller  # noqa: E402
from quad_planner.flatness import flat_state, flat_to_setpoint  # noqa: E402
from quad_sim.dynamics import DynamicsConfig, QuadDynamics  # noqa: E402

NAME = 'sim_speed'
DT_RP = 0.01            # RotorPy's loop step [s]
DT_CTRL = 0.002         # our control period [s]
DT_PHYS = 0.001         # our physics step [s]
GRID_DT_S = 0.01        # position sampling for the accuracy comparison [s]
TIGHT = {'method': 'DOP853', 'rtol': 1e-10, 'atol': 1e-12}


# ---------------------------------------------------------------------------
# loops (each returns wall time, per-part times and positions on the grid)
# ---------------------------------------------------------------------------

def rotorpy_loop(sim_s: float, integrator_kwargs=None) -> dict:
    """RotorPy's bare loop (circle, aero on) for sim_s seconds at dt = 0.01."""
    Multirotor, quad_params, SE3Control = import_rotorpy()
    mr = Multirotor(quad_params, aero=True, integrator_kwargs=integrator_kwargs)
    ctl = SE3Control(quad_params)
    traj = rotorpy_native_trajectory('circle')
    f0 = traj.update(0.0)
    w_hover = math.sqrt(quad_params['mass'] * mr.g / (4.0 * quad_params['k_eta']))
    # RotorPy's usual start: on the reference position and velocity, level, hover speed.
    st = {'x': np.asarray(f0['x'], float), 'v': np.asarray(f0['x_dot'], float),
          'q': np.array([0.0, 0.0, 0.0, 1.0]), 'w': np.zeros(3), 'wind': np.zeros(3),
          'rotor_speeds': np.full(4, w_hover)}
    n = int(round(sim_s / DT_RP))
    every = int(round(GRID_DT_S / DT_RP))
    t_traj = t_ctl = t_dyn = 0.0
    ps = []
    pc = time.perf_counter
    t0 = pc()
    for k in range(n):
        t = k * DT_RP
        a = pc()
        fo = traj.update(t)
        b = pc()
        u = ctl.update(t, st, fo)
        c = pc()
        if k % every == 0:
            ps.append(st['x'])
        st = mr.step(st, u, DT_RP)
        d = pc()
        t_traj += b - a
        t_ctl += c - b
        t_dyn += d - c
    wall = pc() - t0
    ps.append(st['x'])
    return {'wall_s': wall, 'parts_s': {'trajectory': t_traj, 'controller': t_ctl,
                                        'dynamics': t_dyn}, 'p': np.array(ps)}


def ours_loop(sim_s: float, vehicle, setpoints=None, dt_phys: float = DT_PHYS) -> dict:
    """Our loop (circle, rotor drag on) for sim_s seconds: 500 Hz control, physics
    RK4 at dt_phys. setpoints: list of Setpoints per control tick (precomputed), or
    None to compute them in the loop (trajectory sample + flatness)."""
    traj = make_trajectory('circle')
    dyn = QuadDynamics(vehicle, DynamicsConfig())
    ctl = SE3Controller(vehicle, drag_aware=True)
    # The same kind of start as RotorPy's loop: on the reference position and
    # velocity, level, hover speed (the transient exercises the integrators).
    st = level_start(traj, vehicle, GRAVITY_MPS2)
    n = int(round(sim_s / DT_CTRL))
    every = int(round(GRID_DT_S / DT_CTRL))
    t_traj = t_flat = t_ctl = t_dyn = 0.0
    ps = []
    pc = time.perf_counter
    t0 = pc()
    for k in range(n):
        t = k * DT_CTRL
        a = pc()
        if setpoints is None:
            smp = traj.sample(t)
            b = pc()
            sp = flat_to_setpoint(smp, vehicle, True)
        else:
            b = a
            sp = setpoints[k]
        c = pc()
        cmd = ctl.update(t, st, sp)
        d = pc()
        if k % every == 0:
            ps.append(st.p_ned_m)
        st = dyn.simulate(st, cmd, DT_CTRL, dt_phys)
        e = pc()
        t_traj += b - a
        t_flat += c - b
        t_ctl += d - c
        t_dyn += e - d
    wall = pc() - t0
    ps.append(st.p_ned_m)
    return {'wall_s': wall, 'parts_s': {'trajectory': t_traj, 'flatness': t_flat,
                                        'controller': t_ctl, 'dynamics': t_dyn},
            'p': np.array(ps)}


def precompute_setpoints(sim_s: float, vehicle) -> list:
    traj = make_trajectory('circle')
    n = int(round(sim_s / DT_CTRL))
    return [flat_to_setpoint(traj.sample(k * DT_CTRL), vehicle, True) for k in range(n)]


def deviation(p, p_ref) -> dict:
    e = np.linalg.norm(np.asarray(p) - np.asarray(p_ref), axis=1)
    return {'rms_m': float(math.sqrt(np.mean(e * e))), 'max_m': float(e.max())}


def profile_ours(sim_s: float, vehicle, setpoints=None, top: int = 12) -> dict:
    """cProfile of our loop: total and the top functions by own time."""
    pr = cProfile.Profile()
    pr.enable()
    ours_loop(sim_s, vehicle, setpoints=setpoints)
    pr.disable()
    st = pstats.Stats(pr, stream=io.StringIO())
    total = st.total_tt
    rows = []
    for (fn, line, name), (cc, nc, tt, ct, _) in st.stats.items():
        rows.append({'function': f'{Path(fn).name}:{line}({name})', 'calls': nc,
                     'tottime_s': tt, 'cumtime_s': ct})
    rows.sort(key=lambda r: -r['tottime_s'])
    cum = {}
    for (fn, line, name), (cc, nc, tt, ct, _) in st.stats.items():
        if name in ('flat_to_setpoint', 'update', 'simulate', 'sample', 'step_flat', 'rhs',
                    'allocate_unchecked', 'flat_state', '_attitude'):
            key = f'{Path(fn).parent.name}/{Path(fn).name}:{name}'
            cum[key] = cum.get(key, 0.0) + ct
    return {'sim_s': sim_s, 'total_s': total, 'top_tottime': rows[:top],
            'cumtime_s': dict(sorted(cum.items(), key=lambda kv: -kv[1]))}


# ---------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--sim-seconds', type=float, default=3.0,
                    help='simulated time per timed repeat [s]')
    ap.add_argument('--accuracy-seconds', type=float, default=10.0,
                    help='flight time of the accuracy comparison [s]')
    ap.add_argument('--quick', action='store_true', help='short smoke run')
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
    a = ap.parse_args(argv)
    reps = 2 if a.quick else a.repeats
    sim_s = 0.5 if a.quick else a.sim_seconds
    acc_s = 1.0 if a.quick else a.accuracy_seconds
    t_start = time.perf_counter()

    Multirotor, quad_params, _ = import_rotorpy()
    info = machine_info()
    vehicle = load_vehicle('crazyflie')
    RotorPyAdapter(vehicle, quad_params)        # checks the parameter sets are equal

    res = {'sim_seconds_per_repeat': sim_s, 'repeats': reps, 'machine': info,
           'rotorpy_dt_s': DT_RP, 'ours_dt_ctrl_s': DT_CTRL, 'ours_dt_phys_s': DT_PHYS}

    # -- timing (interleaved repeats, so load changes hit all loops alike) -------
    sps = precompute_setpoints(sim_s, vehicle)
    ours_loop(min(sim_s, 0.2), vehicle)          # warm-up (imports, caches)
    rotorpy_loop(min(sim_s, 0.2))
    runs = {'rotorpy': [], 'ours_full': [], 'ours_no_planner': []}
    for _ in range(reps):
        runs['rotorpy'].append(rotorpy_loop(sim_s))
        runs['ours_full'].append(ours_loop(sim_s, vehicle))
        runs['ours_no_planner'].append(ours_loop(sim_s, vehicle, setpoints=sps))
    timing = {}
    for k, rs in runs.items():
        per = [r['wall_s'] / sim_s for r in rs]
        med = sorted(rs, key=lambda r: r['wall_s'])[len(rs) // 2]
        timing[k] = {'wall_per_sim_s': summarize(per),
                     'parts_per_sim_s_median_run': {p: v / sim_s
                                                    for p, v in med['parts_s'].items()}}
    rp = timing['rotorpy']['wall_per_sim_s']['median']
    for k in ('ours_full', 'ours_no_planner'):
        timing[k]['speedup_vs_rotorpy'] = rp / timing[k]['wall_per_sim_s']['median']
        # ratio of the medians, and the range it spans over the repeats
        timing[k]['speedup_range'] = [
            timing['rotorpy']['wall_per_sim_s']['min'] / timing[k]['wall_per_sim_s']['max'],
            timing['rotorpy']['wall_per_sim_s']['max'] / timing[k]['wall_per_sim_s']['min']]
    res['timing'] = timing
    for k, v in timing.items():
        print(f"{k:18s} {fmt_stats(v['wall_per_sim_s'], '{:.4f}')} s per simulated s", flush=True)

    # -- accuracy against each one's tight reference ---------------------------
    acc = {}
    sp_acc = precompute_setpoints(acc_s, vehicle)
    r_def = rotorpy_loop(acc_s)
    r_tight = rotorpy_loop(acc_s, TIGHT)
    acc['rotorpy'] = {'run': 'RK45 default (rtol 1e-3, atol 1e-6), dt 0.01',
                      'reference': 'DOP853 rtol 1e-10 atol 1e-12, dt 0.01',
                      **deviation(r_def['p'], r_tight['p']),
                      'reference_wall_s': r_tight['wall_s']}
    o_def = ours_loop(acc_s, vehicle, setpoints=sp_acc)
    o_fine = ours_loop(acc_s, vehicle, setpoints=sp_acc, dt_phys=DT_PHYS / 10.0)
    acc['ours'] = {'run': 'RK4 1 ms, control 500 Hz', 'reference': 'RK4 0.1 ms, control 500 Hz',
                   **deviation(o_def['p'], o_fine['p']), 'reference_wall_s': o_fine['wall_s']}
    res['accuracy'] = {'flight_s': acc_s, **acc}
    for k in ('rotorpy', 'ours'):
        print(f"accuracy {k}: RMS {acc[k]['rms_m']:.3e} m, max {acc[k]['max_m']:.3e} m")

    # -- where our time goes -----------------------------------------------------
    res['profile'] = profile_ours(min(sim_s, 1.0), vehicle)
    res['profile_no_planner'] = profile_ours(min(sim_s, 1.0), vehicle, setpoints=sps)

    # -- batch: quote bench_dynamics.py ------------------------------------------
    dj = RESULTS_DIR / 'dynamics.json'
    if dj.exists():
        d = json.loads(dj.read_text())
        res['batch_from_dynamics_json'] = d.get('batch')
        res['dynamics_json_date'] = (d.get('machine') or {}).get('date_utc') if isinstance(
            d.get('machine'), dict) else None
        flat = d.get('scalar', {}).get('QuadDynamics.step_flat', {})
        res['scalar_step_flat_median_us'] = flat.get('median_us') or (
            flat.get('median') * 1e6 if flat.get('median') else None)

    smp = make_trajectory('circle').sample(1.0)
    res['flatness_iterations'] = flat_state(smp, vehicle, True).iterations
    res['total_wall_s'] = time.perf_counter() - t_start
    # A smoke run (--quick) neither replaces the real results nor BENCHMARKS.md.
    out = write_json(NAME + ('.quick' if a.quick else ''), res)
    md = render_markdown(res, info)
    print(md)
    if not (a.no_md or a.quick):
        update_section(NAME, md)
    print(f'wrote {out}' + ('' if (a.no_md or a.quick) else ' and BENCHMARKS.md'))
    return 0


def render_markdown(res: dict, info: dict) -> str:
    T = res['timing']
    rp = T['rotorpy']['wall_per_sim_s']
    lines = [section_header('Closed-loop simulation speed vs RotorPy (issue 8, benchmark 2)',
                            info).rstrip('\n'), '']
    lines.append(
        f"Crazyflie, circle r = 1 m at 1 m/s, rotor drag on; {res['repeats']} repeats of "
        f"{res['sim_seconds_per_repeat']:g} simulated seconds each (interleaved). Wall time "
        'per simulated second, min / median / max. Goal: >= 10x faster than RotorPy while '
        'stepping 10x finer.')
    lines.append('')
    hdr = ['loop', 'step', 'wall s per simulated s (min / median / max)',
           'speed-up vs RotorPy (median; range)', 'goal >= 10x']
    rows = [['RotorPy bare loop: trajectory + SE3Control + Multirotor.step', '10 ms (RK45 inside)',
             fmt_stats(rp, '{:.4f}'), '1', '']]
    names = {'ours_full': 'ours, full loop: Circle.sample + flat_to_setpoint(drag) + '
                          'SE3Controller.update (500 Hz) + QuadDynamics.simulate',
             'ours_no_planner': 'ours, setpoints precomputed: SE3Controller.update (500 Hz) + '
                                'QuadDynamics.simulate'}
    for k in ('ours_full', 'ours_no_planner'):
        s = T[k]['speedup_vs_rotorpy']
        lo, hi = T[k]['speedup_range']
        rows.append([names[k], '1 ms RK4', fmt_stats(T[k]['wall_per_sim_s'], '{:.4f}'),
                     f'{s:.2f}x ({lo:.2f}-{hi:.2f})',
                     'met' if s >= 10 else f'NOT met ({s:.2f}x)'])
    lines.append(md_table(hdr, rows, 'llrrl'))
    lines.append('')
    best = max(T[k]['speedup_vs_rotorpy'] for k in ('ours_full', 'ours_no_planner'))
    if best < 10:
        budget = rp['median'] / 10.0
        pf = T['ours_full']['parts_per_sim_s_median_run']
        n_ctl = 1.0 / res['ours_dt_ctrl_s']
        n_phys = 1.0 / res['ours_dt_phys_s']
        b = res.get('batch_from_dynamics_json') or {}
        b1024 = b.get('1024')
        lines.append(
            f"**Goal not met.** What limits it: 10x RotorPy's median leaves {budget * 1e3:.1f} ms "
            f"per simulated second, i.e. {budget / n_phys * 1e6:.1f} us per 1 ms physics step "
            'including half a controller update. Measured (median full-loop run): dynamics '
            f"{pf['dynamics'] * 1e3:.0f} ms ({pf['dynamics'] / n_phys * 1e6:.0f} us per RK4 step: "
            'four pure-Python derivative evaluations), controller '
            f"{pf['controller'] * 1e3:.0f} ms "
            f"({pf['controller'] / n_ctl * 1e6:.0f} us per update), "
            f"flatness {pf['flatness'] * 1e3:.0f} ms ({pf['flatness'] / n_ctl * 1e6:.0f} us per "
            f"call, {res['flatness_iterations']} drag fixed-point iterations). What would move it: "
            '(1) setpoints computed ahead (a planner-side table or interpolation; this is the '
            '"setpoints precomputed" row), or a warm start of the drag iteration from the previous '
            'tick plus scalar-float arithmetic in the flatness map; (2) compiled kernels (numba, '
            'Cython or C) for the RK4 derivative and the controller update: CPython interpreter '
            'overhead, not arithmetic, sets the per-step cost here, and the budget above needs '
            'a step of a few microseconds; (3) for many vehicles, BatchDynamics with a vectorised '
            'controller' + (f" (N = 1024: {1e6 / b1024['vehicle_steps_per_s_median']:.1f} us per "
                            'vehicle-step of physics)' if b1024 else '') + '.')
        lines.append('')
    lines.append('Breakdown of the median run [ms per simulated second]:')
    lines.append('')
    parts = ['trajectory', 'flatness', 'controller', 'dynamics']
    prow = []
    for k, lab in (('rotorpy', 'RotorPy'), ('ours_full', 'ours, full loop'),
                   ('ours_no_planner', 'ours, setpoints precomputed')):
        p = T[k]['parts_per_sim_s_median_run']
        prow.append([lab] + [f'{p[x] * 1e3:.1f}' if x in p else '-' for x in parts])
    lines.append(md_table(['loop'] + [f'{x} [ms]' for x in parts], prow))
    lines.append('')
    A = res['accuracy']
    lines.append(f"Accuracy, {A['flight_s']:g} s flights, position deviation from each "
                 "simulator's own tight reference (same controller, same control timing, same "
                 "start: on the reference position and velocity, level, hover speed):")
    lines.append('')
    lines.append(md_table(
        ['simulator', 'run', 'reference', 'RMS [m]', 'max [m]'],
        [['RotorPy', A['rotorpy']['run'], A['rotorpy']['reference'],
          f"{A['rotorpy']['rms_m']:.2e}", f"{A['rotorpy']['max_m']:.2e}"],
         ['ours', A['ours']['run'], A['ours']['reference'], f"{A['ours']['rms_m']:.2e}",
          f"{A['ours']['max_m']:.2e}"]], 'lllrr'))
    lines.append('')
    for key, label in (('profile', 'full loop'), ('profile_no_planner', 'setpoints precomputed')):
        prof = res[key]
        tot = prof['total_s']
        cum = prof['cumtime_s']

        def share(sub, cum=cum, tot=tot):
            v = sum(x for k, x in cum.items() if k.endswith(sub))
            return f'{100 * v / tot:.0f} %' if tot else '-'
        lines.append(
            f"Profile of our loop, {label} (cProfile, {prof['sim_s']:g} simulated s, "
            f"{tot:.2f} s under the profiler): `flat_to_setpoint` "
            f"{share('flatness.py:flat_to_setpoint')}, `SE3Controller.update` "
            f"{share('se3.py:update')}, `QuadDynamics.simulate` {share('dynamics.py:simulate')}. "
            'Top functions by own time: ' + ', '.join(
                f"`{r['function']}` {100 * r['tottime_s'] / tot:.0f} %"
                for r in prof['top_tottime'][:6]) + '.')
        lines.append('')
    b = res.get('batch_from_dynamics_json')
    if b:
        lines.append('BatchDynamics (from `bench/results/dynamics.json`, section `dynamics`): ' +
                     ', '.join(f"N = {n}: {v['vehicle_steps_per_s_median']:.3g} vehicle-steps/s"
                               for n, v in b.items()) +
                     (f"; scalar `step_flat`: {1e6 / res['scalar_step_flat_median_us']:.3g} "
                      'steps/s' if res.get('scalar_step_flat_median_us') else '') + '.')
        lines.append('')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
