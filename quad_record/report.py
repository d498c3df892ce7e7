"""quad_record.report: an AnalysisReport as text, and two of them compared (the third
layer, beside quad_record.plots: decode -> metrics -> report and plots -> CLI)."""
from __future__ import annotations

import math
from typing import Callable

from quad_record.metrics import AnalysisReport

JSON_COMPARE_SCHEMA = 'quad_flight.compare/2'

def _f(x, fmt='{:.4g}'):
    if x is None:
        return '-'
    if isinstance(x, (list, tuple)):
        return '[' + ', '.join(_f(v, fmt) for v in x) + ']'
    return fmt.format(x)


def format_report(r: AnalysisReport) -> str:
    base = {True: 'wall clock', False: 'sim time', None: '-'}[r.log_time_is_wall]
    L = [f'recording: {r.recording}' + ('' if r.complete else '  (PARTIAL)'),
         f'namespace: {r.namespace or "/"}   messages: {r.messages}   bytes: {r.bytes}   '
         f'log time: {base}']
    for p in r.problems:
        L.append(f'  ! {p}')
    for w in r.warnings:
        L.append(f'  warning: {w}')
    L.append('')
    L.append(f'{"topic":32s} {"type":42s} {"count":>7s} {"rate Hz":>9s} {"max gap s":>10s} '
             f'{"gaps":>7s} {"dups":>5s}  timed on')
    for name, t in r.topics.items():
        L.append(f'{name:32s} {t.type:42s} {t.count:7d} {_f(t.rate_hz, "{:9.2f}"):>9s} '
                 f'{_f(t.max_gap_s, "{:10.4f}"):>10s} {_f(t.gaps, "{:d}"):>7s} {t.duplicates:5d}  '
                 + ('stamps' if t.time_base == 'stamp' else 'log time')
                 + (f' ({t.out_of_order} out of order)' if t.out_of_order else ''))
    L.append('')
    tr = r.tracking
    if tr is None:
        L.append('tracking: no odom_ned / setpoint pairs')
    else:
        m = tr.matched
        L.append(f'tracking (match tolerance {tr.match_tolerance_s} s): exact {m["exact"]}, '
                 f'interp {m["interp"]}, nearest {m["nearest"]}, unmatched {m["unmatched"]}')
        L.append('  measured against the setpoint reference: odom_ned - setpoint, position and '
                 'velocity in NED; attitude = angle from q_ned_frd_des to q_ned_frd; yaw = '
                 'yaw(q_ned_frd) - the flat-output yaw')
        for name, e in (('position error [m]', tr.position_error_m),
                        ('velocity error [m/s]', tr.velocity_error_mps)):
            if e is not None:
                L.append(f'  {name:22s} RMS x,y,z {_f(e.rms)}  max|.| {_f(e.max_abs)}  '
                         f'mean {_f(e.mean)}  RMS norm {_f(e.rms_norm)}  max norm {_f(e.max_norm)}'
                         f' at t={_f(e.t_max_norm_s, "{:.3f}")} s')
        for name, e in (('attitude error [rad]', tr.attitude_error_rad),
                        ('yaw error [rad]', tr.yaw_error_rad)):
            if e is not None:
                L.append(f'  {name:22s} RMS {_f(e.rms)}  max|.| {_f(e.max_abs)}  mean {_f(e.mean)}')
    mo = r.motors
    if mo is not None:
        L.append(f'motors: {mo.n} commands, limits [{mo.rotor_speed_min_radps:.0f}, '
                 f'{mo.rotor_speed_max_radps:.0f}] rad/s ({mo.limits_source})')
        L.append(f'  at max {_f(mo.frac_at_max, "{:.3f}")}  at min {_f(mo.frac_at_min, "{:.3f}")}  '
                 f'any saturated {mo.frac_any_saturated:.3f}')
        L.append(f'  observed max {_f(mo.observed_max_radps, "{:.0f}")}  min '
                 f'{_f(mo.observed_min_radps, "{:.0f}")}  mean {_f(mo.mean_radps, "{:.0f}")}')
    g = r.ground
    if g is not None:
        L.append(f'ground: started on ground {g.started_on_ground}, touchdowns {g.touchdowns}, '
                 f'crashes {g.crashes}, time on ground {g.ground_time_s:.2f} s, '
                 f'min z_ned {_f(g.min_z_ned_m, "{:.3f}")} m')
        for e in g.events[:10]:
            L.append(f'  t={e["t_s"]:.3f} s impact {e["impact_speed_mps"]:.2f} m/s tilt '
                     f'{math.degrees(e["max_tilt_rad"]):.1f} deg{"  CRASH" if e["crash"] else ""}')
    tm = r.timing
    L.append(f'timing: sim span {_f(tm.sim_span_s, "{:.3f}")} s ({tm.sim_source or "-"}), wall span '
             f'{_f(tm.wall_span_s, "{:.3f}")} s ({tm.wall_source or "-"}), real-time factor '
             f'{_f(tm.real_time_factor, "{:.3f}")}')
    if tm.first_state_s is not None:
        L.append(f'states: t = {tm.first_state_s:.3f} .. {tm.last_state_s:.3f} s, every '
                 f'{_f(tm.state_period_s, "{:g}")} s, {tm.states_missing} missing')
    L += format_provenance(r.provenance)
    return '\n'.join(L)


def _v(x) -> str:
    return f'{x:g}' if isinstance(x, float) else str(x)


def format_provenance(p) -> list:
    """Lines: who recorded it, the attachments, whose parameters, every run-time change."""
    if p is None or (p.version is None and not p.nodes and not p.attachments):
        return ['recorded parameters: none (not recorded by quad_flight >= 0.1 recorder)']
    nodes = ', '.join(f'{n} ({len(d["parameters"])})' for n, d in p.nodes.items())
    L = [f'recorded by quad_flight {p.version or "?"} ({p.time or "?"} time); parameters of '
         f'{nodes or "no node"}' + (f'; attached: {", ".join(p.attachments)}'
                                    if p.attachments else '')]
    for node, d in p.nodes.items():
        for c in d['changes']:
            L.append(f'  run-time change t={c["t_s"]:.3f} s {node}: '
                     + ', '.join(f'{k}={_v(v)}' for k, v in c['changed'].items()))
    return L


def parameter_differences(a, b) -> list[tuple[str, str, object, object]]:
    """(node, parameter, A value, B value) for every start-up parameter that differs between
    two recordings' provenance (a node missing on one side: value None)."""
    pa = a.provenance.nodes if a.provenance else {}
    pb = b.provenance.nodes if b.provenance else {}
    out = []
    for node in sorted(set(pa) | set(pb)):
        va = pa.get(node, {}).get('parameters', {})
        vb = pb.get(node, {}).get('parameters', {})
        da = pa.get(node, {}).get('vehicle_definition')
        db = pb.get(node, {}).get('vehicle_definition')
        for k in sorted(set(va) | set(vb)):
            if k in ('output', 'attachments'):       # the file names of the runs themselves
                continue
            if k == 'vehicle' and da is not None and da == db:
                continue      # the same vehicle, named once by name and once by file
            if va.get(k) != vb.get(k):
                out.append((node, k, va.get(k), vb.get(k)))
    return out


#: Metrics of the compare table: (label, getter).
COMPARE_METRICS: list[tuple[str, Callable]] = [
    ('messages', lambda r: r.messages),
    ('pos RMS norm [m]', lambda r: r.tracking and r.tracking.position_error_m and r.tracking.position_error_m.rms_norm),
    ('pos max norm [m]', lambda r: r.tracking and r.tracking.position_error_m and r.tracking.position_error_m.max_norm),
    ('vel RMS norm [m/s]', lambda r: r.tracking and r.tracking.velocity_error_mps and r.tracking.velocity_error_mps.rms_norm),
    ('att RMS [rad]', lambda r: r.tracking and r.tracking.attitude_error_rad and r.tracking.attitude_error_rad.rms),
    ('att max [rad]', lambda r: r.tracking and r.tracking.attitude_error_rad and r.tracking.attitude_error_rad.max_abs),
    ('yaw RMS [rad]', lambda r: r.tracking and r.tracking.yaw_error_rad and r.tracking.yaw_error_rad.rms),
    ('motor any saturated', lambda r: r.motors and r.motors.frac_any_saturated),
    ('touchdowns', lambda r: r.ground and r.ground.touchdowns),
    ('crashes', lambda r: r.ground and r.ground.crashes),
    ('sim span [s]', lambda r: r.timing.sim_span_s),
    ('real-time factor', lambda r: r.timing.real_time_factor),
]


def compare_rows(a: AnalysisReport, b: AnalysisReport) -> list[tuple[str, object, object, object]]:
    rows = []
    for name, get in COMPARE_METRICS:
        va, vb = get(a), get(b)
        va = None if va is False else va
        vb = None if vb is False else vb
        d = vb - va if isinstance(va, (int, float)) and isinstance(vb, (int, float)) else None
        rows.append((name, va, vb, d))
    return rows


def format_compare(a: AnalysisReport, b: AnalysisReport) -> str:
    L = [f'A: {a.recording}' + ('' if a.complete else '  (PARTIAL)'),
         f'B: {b.recording}' + ('' if b.complete else '  (PARTIAL)')]
    for p in a.problems:
        L.append(f'  ! A: {p}')
    for p in b.problems:
        L.append(f'  ! B: {p}')
    L.append(f'{"metric":24s} {"A":>12s} {"B":>12s} {"B - A":>12s}')
    for name, va, vb, d in compare_rows(a, b):
        L.append(f'{name:24s} {_f(va):>12s} {_f(vb):>12s} {_f(d):>12s}')
    diffs = parameter_differences(a, b)
    if diffs:
        L.append('parameters that differ (start-up values):')
        for node, k, va, vb in diffs:
            L.append(f'  {node} {k}: A {_v(va)}  B {_v(vb)}')
    elif a.provenance and b.provenance and a.provenance.nodes and b.provenance.nodes:
        L.append('parameters: the same start-up values in A and B')
    return '\n'.join(L)
