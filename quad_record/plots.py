"""Figures of an analysis (matplotlib, Agg backend: no display needed) and an HTML page that
embeds them (base64 PNG, so the page is one self-contained file).

Frames: positions are plotted in NED as recorded, with the vertical axis shown as altitude
-z_ned (up) so the 3D view looks the right way up. Units: m, m/s, rad, rad/s.

Files written into the output directory (only these names are ever written):
  single: path3d.png, tracking.png, attitude.png, rates.png, errors.png, motors.png,
          index.html
  compare: the same names, A and B overlaid (legends name the two files)

Every figure is titled with the recording, its scenario (the attached scenario file,
quad_record.provenance) and the vehicle. path3d: top-down view (equal axes) beside the
3-D view, reference drawn over the odometry so both show, start and end marked;
tracking: per axis position actual vs reference; attitude: roll, pitch, yaw actual vs
desired; rates: body rates actual vs the setpoints' feed-forward, and the collective thrust
(feed-forward vs k_f sum w^2 of the commanded rotor speeds); errors: position and velocity errors
in mm and mm/s, attitude and yaw in degrees; motors: zoomed to the commanded range, the
rotor-speed limits and the saturation band shaded. The HTML page holds the figures,
the metrics, the topic table, the warnings and the recorded parameters.
"""
from __future__ import annotations

import base64
import html
import math
from pathlib import Path

import numpy as np

from quad_record.report import COMPARE_METRICS, compare_rows

FIGURES = ('path3d.png', 'tracking.png', 'attitude.png', 'rates.png', 'errors.png',
           'motors.png')


def _plt():
    import matplotlib
    matplotlib.use('Agg', force=True)
    import matplotlib.pyplot as plt
    return plt


def _prepare_dir(out, overwrite: bool) -> Path:
    p = Path(out)
    if p.exists():
        if not overwrite:
            raise FileExistsError(f'{p} exists')
        if not p.is_dir():
            raise NotADirectoryError(str(p))
    else:
        p.mkdir(parents=True)
    return p


def _title(report) -> str:
    """'<file> | scenario <name> | vehicle <name>' of a report."""
    prov = report.provenance
    scen = (Path(prov.attachments[0]).stem if prov is not None and prov.attachments else '-')
    return f'{Path(report.recording).name} | scenario {scen} | vehicle {report.vehicle}'


def _enu(a: np.ndarray, k: int = 1):
    """(East, North, altitude) columns of NED rows whose north is column k."""
    return a[:, k + 1], a[:, k], -a[:, k + 2]


def _paths(ax2, ax3, s, color=None, prefix=''):
    """Top-down (ax2) and 3-D (ax3): odometry first, reference over it (dashed, so a
    sub-millimetre error still shows both), plan faint, start and end marked."""
    if s.plan is not None and len(s.plan):
        e, n, u = _enu(s.plan, 0)
        ax2.plot(e, n, '-', color='0.8', lw=3, label=f'{prefix}plan', zorder=1)
        ax3.plot(e, n, u, '-', color='0.8', lw=3, label=f'{prefix}plan')
    if len(s.odom):
        e, n, u = _enu(s.odom)
        ax2.plot(e, n, '-', color=color or 'tab:blue', lw=2.2, label=f'{prefix}odometry', zorder=2)
        ax3.plot(e, n, u, '-', color=color or 'tab:blue', lw=2.2, label=f'{prefix}odometry')
        for ax, args in ((ax2, (e[[0]], n[[0]])), (ax3, (e[[0]], n[[0]], u[[0]]))):
            ax.plot(*args, 'o', color='tab:green', ms=7, label=f'{prefix}start', zorder=4)
        for ax, args in ((ax2, (e[[-1]], n[[-1]])), (ax3, (e[[-1]], n[[-1]], u[[-1]]))):
            ax.plot(*args, 'X', color='tab:red', ms=8, label=f'{prefix}end', zorder=4)
    if len(s.ref):
        e, n, u = _enu(s.ref)
        ax2.plot(e, n, '--', color='k' if color is None else color, lw=1.0, alpha=0.9,
                 label=f'{prefix}reference', zorder=3)
        ax3.plot(e, n, u, '--', color='k' if color is None else color, lw=1.0,
                 label=f'{prefix}reference')


def _finish_paths(ax2, ax3):
    ax2.set_aspect('equal', adjustable='datalim')
    ax2.set_xlabel('East [m]')
    ax2.set_ylabel('North [m]')
    ax2.set_title('top-down')
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=7, loc='best')
    # metric aspect (a 5 mm altitude wobble must not look like a 1 m climb), with a
    # floor on the vertical extent so a level flight still shows some height
    lims = [ax3.get_xlim3d(), ax3.get_ylim3d(), ax3.get_zlim3d()]
    ext = [max(hi - lo, 1e-6) for lo, hi in lims]
    horiz = max(ext[0], ext[1])
    if ext[2] < 0.2 * horiz:
        mid = 0.5 * sum(lims[2])
        ax3.set_zlim3d(mid - 0.1 * horiz, mid + 0.1 * horiz)
        ext[2] = 0.2 * horiz
    ax3.set_box_aspect(ext)
    from matplotlib.ticker import MaxNLocator
    ax3.zaxis.set_major_locator(MaxNLocator(4))   # a flat box has room for few labels
    ax3.set_xlabel('East [m]')
    ax3.set_ylabel('North [m]')
    ax3.set_zlabel('altitude [m]')
    ax3.set_title('3-D (NED shown as East / North / up)')


def _save(fig, path: Path):
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    _plt().close(fig)


def _paths_fig(series_list, labels, title):
    plt = _plt()
    fig = plt.figure(figsize=(13, 6))
    ax2 = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection='3d')
    colors = [None] if len(series_list) == 1 else ['tab:blue', 'tab:red']
    for s, lab, c in zip(series_list, labels, colors):
        _paths(ax2, ax3, s, c, f'{lab} ' if lab else '')
    _finish_paths(ax2, ax3)
    fig.suptitle(title, fontsize=10)
    return fig


def _finish_stack(fig, axs, suptitle: str, ncol: int = 1):
    """Grid and legend on each panel of a stacked figure, and its title."""
    for ax in axs:
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8, loc='upper right', ncol=ncol)
    fig.suptitle(suptitle, fontsize=10)
    return fig


def _tracking_fig(series_list, labels, title):
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    styles = ['-', '-.']
    for j, (s, lab) in enumerate(zip(series_list, labels)):
        pre = f'{lab} ' if lab else ''
        for k, axis in enumerate(('north', 'east', 'down')):
            if len(s.odom):
                axs[k].plot(s.odom[:, 0], s.odom[:, 1 + k], styles[j % 2], lw=2,
                            color='tab:blue' if j == 0 else 'tab:red', label=f'{pre}actual')
            if len(s.ref):
                axs[k].plot(s.ref[:, 0], s.ref[:, 1 + k], '--', lw=1, color='k',
                            label=f'{pre}reference')
            axs[k].set_ylabel(f'{axis} (NED) [m]')
    axs[-1].set_xlabel('time [s]')
    return _finish_stack(fig, axs, f'position, actual vs reference | {title}')


def _attitude_fig(series_list, labels, title):
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for j, (s, lab) in enumerate(zip(series_list, labels)):
        a = s.attitude
        if not len(a):
            continue
        pre = f'{lab} ' if lab else ''
        color = 'tab:blue' if j == 0 else 'tab:red'
        for k, name in enumerate(('roll', 'pitch', 'yaw')):
            axs[k].plot(a[:, 0], np.degrees(a[:, 1 + k]), '-' if j == 0 else '-.', lw=2,
                        color=color, label=f'{pre}actual')
            axs[k].plot(a[:, 0], np.degrees(a[:, 4 + k]), '--', lw=1, color='k',
                        label=f'{pre}desired')
            axs[k].set_ylabel(f'{name} (ZYX of q_ned_frd) [deg]')
    axs[-1].set_xlabel('time [s]')
    return _finish_stack(fig, axs, f'attitude, actual vs desired | {title}')


def _rates_fig(series_list, labels, title):
    """Body rates actual vs the setpoints' feed-forward, and the collective thrust: the
    feed-forward against the one the commanded rotor speeds give (k_f sum w^2, motor lag
    not included)."""
    plt = _plt()
    fig, axs = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for j, (s, lab) in enumerate(zip(series_list, labels)):
        a = s.attitude
        pre = f'{lab} ' if lab else ''
        color = 'tab:blue' if j == 0 else 'tab:red'
        style = '-' if j == 0 else '-.'
        if len(a):
            for k, name in enumerate(('p (roll rate)', 'q (pitch rate)', 'r (yaw rate)')):
                axs[k].plot(a[:, 0], np.degrees(a[:, 7 + k]), style, lw=2, color=color,
                            label=f'{pre}actual')
                axs[k].plot(a[:, 0], np.degrees(a[:, 10 + k]), '--', lw=1, color='k',
                            label=f'{pre}feed-forward')
                axs[k].set_ylabel(f'{name} [deg/s]')
            axs[3].plot(a[:, 0], a[:, 13], '--', lw=1, color='k', label=f'{pre}feed-forward')
        cmd = s.thrust_cmd
        if cmd is not None and len(cmd):
            axs[3].plot(cmd[:, 0], cmd[:, 1], style, lw=1.5, color=color,
                        label=f'{pre}commanded (k_f sum w_cmd^2)')
    axs[3].set_ylabel('collective thrust [N]')
    axs[3].set_xlabel('time [s]')
    return _finish_stack(fig, axs, f'body rates omega_frd and thrust, actual vs feed-forward '
                         f'| {title}')


def _errors_fig(series_list, labels, title):
    plt = _plt()
    fig, axs = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for s, lab in zip(series_list, labels):
        e = s.errors
        pre = f'{lab} ' if lab else ''
        if not len(e):
            continue
        t = e[:, 0]
        if len(series_list) == 1:
            for k, ax_name in enumerate(('north', 'east', 'down')):
                axs[0].plot(t, 1e3 * e[:, 1 + k], lw=1, label=f'e_{ax_name}')
        else:
            axs[0].plot(t, 1e3 * np.linalg.norm(e[:, 1:4], axis=1), lw=1, label=f'{pre}|e_p|')
        axs[1].plot(t, 1e3 * e[:, 4], lw=1, label=f'{pre}|e_v|')
        axs[2].plot(t, np.degrees(e[:, 5]), lw=1, label=f'{pre}attitude')
        axs[3].plot(t, np.degrees(e[:, 6]), lw=1, label=f'{pre}yaw')
    axs[0].set_ylabel('position error [mm]')
    axs[1].set_ylabel('velocity error [mm/s]')
    axs[2].set_ylabel('attitude error [deg]')
    axs[3].set_ylabel('yaw error [deg]')
    axs[3].set_xlabel('time [s]')
    return _finish_stack(fig, axs, f'tracking errors (odometry - reference) | {title}')


def _motors_fig(series_list, labels, title, sat_tol: float = 0.0):
    plt = _plt()
    fig, ax = plt.subplots(1, 1, figsize=(11, 4.8))
    styles = ['-', '--']
    lo = hi = None
    for j, (s, lab) in enumerate(zip(series_list, labels)):
        m = s.motors
        if not len(m):
            continue
        lo = float(m[:, 1:].min()) if lo is None else min(lo, float(m[:, 1:].min()))
        hi = float(m[:, 1:].max()) if hi is None else max(hi, float(m[:, 1:].max()))
        for k in range(4):
            ax.plot(m[:, 0], m[:, 1 + k], styles[j % 2], lw=1, color=f'C{k}',
                    label=f'{lab + " " if lab else ""}rotor_{k}')
    s0 = series_list[0]
    w_max, w_min = s0.rotor_speed_max_radps, s0.rotor_speed_min_radps
    if lo is not None:
        pad = max(0.1 * (hi - lo), 5.0)
        ax.set_ylim(lo - pad, hi + pad)
    band = sat_tol * (w_max - w_min)
    ax.axhspan(w_max - band, w_max + 1e6, color='r', alpha=0.12, label='at max (saturated)')
    ax.axhspan(w_min - 1e6, w_min + band, color='k', alpha=0.10, label='at min (saturated)')
    head = '' if hi is None else (f'; headroom to max {w_max - hi:.0f} rad/s, '
                                  f'to min {lo - w_min:.0f} rad/s')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('commanded rotor speed [rad/s]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc='lower right')
    fig.suptitle(f'motor commands (limits [{w_min:.0f}, {w_max:.0f}] rad/s{head}) | {title}',
                 fontsize=10)
    return fig


_CSS = ('body{font-family:sans-serif;margin:2em;max-width:1300px}table{border-collapse:collapse;'
        'margin:0.5em 0 1em}td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}'
        'td:first-child,th:first-child{text-align:left}img{max-width:100%}'
        '.warn{color:#a00}details{margin:0.3em 0}code{font-size:90%}')


def _html(out: Path, title: str, sections: list[str], notes: list[str]):
    parts = [f'<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>',
             f'<style>{_CSS}</style></head><body>', f'<h1>{html.escape(title)}</h1>']
    if notes:
        parts.append('<h2>warnings</h2>')
        parts += [f'<p class="warn">{html.escape(n)}</p>' for n in notes]
    parts += sections
    for name in FIGURES:
        data = base64.b64encode((out / name).read_bytes()).decode('ascii')
        parts.append(f'<h2>{html.escape(name[:-4])}</h2><img alt="{name}" src="data:image/png;base64,{data}">')
    parts.append('</body></html>')
    (out / 'index.html').write_text('\n'.join(parts), encoding='utf-8')


def _fmt(v):
    if v is None:
        return '-'
    if isinstance(v, float):
        return f'{v:.4g}' if math.isfinite(v) else '-'
    return html.escape(str(v))


def _topics_html(report, label='') -> str:
    rows = ''.join(
        f'<tr><td>{html.escape(n)}</td><td>{html.escape(t.type)}</td><td>{t.count}</td>'
        f'<td>{_fmt(t.rate_hz)}</td><td>{_fmt(t.max_gap_s)}</td><td>{_fmt(t.gaps)}</td>'
        f'<td>{t.duplicates}</td><td>{"stamps" if t.time_base == "stamp" else "log time"}</td></tr>'
        for n, t in report.topics.items())
    return (f'<h2>topics{html.escape(label)}</h2><table><tr><th>topic</th><th>type</th>'
            '<th>count</th><th>rate Hz</th><th>max gap s</th><th>gaps (&gt; 1.5 T)</th>'
            f'<th>dups</th><th>timed on</th></tr>{rows}</table>')


def _parameters_html(report, label='') -> str:
    p = report.provenance
    if p is None or not p.nodes:
        return f'<h2>recorded parameters{html.escape(label)}</h2><p>none in this recording</p>'
    out = [f'<h2>recorded parameters{html.escape(label)}</h2>',
           f'<p>quad_flight {html.escape(str(p.version))}, {html.escape(str(p.time))} time; '
           f'attached: {html.escape(", ".join(p.attachments) or "-")}</p>']
    for node, d in p.nodes.items():
        rows = ''.join(f'<tr><td>{html.escape(k)}</td><td><code>{_fmt(v)}</code></td></tr>'
                       for k, v in sorted(d['parameters'].items()))
        changes = ''.join(
            f'<li>t = {c["t_s"]:.3f} s: ' + html.escape(', '.join(
                f'{k} = {v}' for k, v in c['changed'].items())) + '</li>'
            for c in d['changes'])
        out.append(f'<details><summary>{html.escape(node)} ({len(d["parameters"])} parameters'
                   f'{", " + str(len(d["changes"])) + " run-time changes" if d["changes"] else ""})'
                   f'</summary><table>{rows}</table>'
                   + (f'<ul>{changes}</ul>' if changes else '') + '</details>')
    return ''.join(out)


def _sat_tol() -> float:
    from quad_record.metrics import AnalysisOptions
    return AnalysisOptions().sat_tol


def write_report_figures(report, out, overwrite: bool = False) -> list[Path]:
    """Figures of one AnalysisReport into directory ``out`` (created; must not exist unless
    overwrite). Returns the written paths."""
    d = _prepare_dir(out, overwrite)
    s = report.series
    title = _title(report)
    _save(_paths_fig([s], [''], f'path | {title}'), d / 'path3d.png')
    _save(_tracking_fig([s], [''], title), d / 'tracking.png')
    _save(_attitude_fig([s], [''], title), d / 'attitude.png')
    _save(_rates_fig([s], [''], title), d / 'rates.png')
    _save(_errors_fig([s], [''], title), d / 'errors.png')
    _save(_motors_fig([s], [''], title, _sat_tol()), d / 'motors.png')
    rows = ''.join(f'<tr><td>{html.escape(n)}</td><td>{_fmt(g(report))}</td></tr>'
                   for n, g in COMPARE_METRICS)
    sections = [f'<h2>metrics</h2><table><tr><th>metric</th><th>value</th></tr>{rows}</table>',
                _topics_html(report), _parameters_html(report)]
    _html(d, f'Flight analysis: {title}', sections, report.problems + report.warnings)
    return [d / n for n in FIGURES + ('index.html',)]


def write_compare_figures(a, b, out, overwrite: bool = False) -> list[Path]:
    """A vs B overlay figures and a metrics table into ``out``; the legends and titles
    name the two recordings."""
    d = _prepare_dir(out, overwrite)
    la, lb = f'A ({Path(a.recording).name})', f'B ({Path(b.recording).name})'
    title = f'A: {_title(a)}  vs  B: {_title(b)}'
    _save(_paths_fig([a.series, b.series], [la, lb], 'path | ' + title), d / 'path3d.png')
    _save(_tracking_fig([a.series, b.series], [la, lb], title), d / 'tracking.png')
    _save(_attitude_fig([a.series, b.series], [la, lb], title), d / 'attitude.png')
    _save(_rates_fig([a.series, b.series], [la, lb], title), d / 'rates.png')
    _save(_errors_fig([a.series, b.series], [la, lb], title), d / 'errors.png')
    _save(_motors_fig([a.series, b.series], [la, lb], title, _sat_tol()), d / 'motors.png')
    rows = ''.join(f'<tr><td>{html.escape(n)}</td><td>{_fmt(va)}</td><td>{_fmt(vb)}</td><td>{_fmt(df)}</td></tr>'
                   for n, va, vb, df in compare_rows(a, b))
    from quad_record.report import parameter_differences
    diffs = ''.join(f'<tr><td>{html.escape(node)}</td><td>{html.escape(k)}</td>'
                    f'<td><code>{_fmt(va)}</code></td><td><code>{_fmt(vb)}</code></td></tr>'
                    for node, k, va, vb in parameter_differences(a, b))
    sections = [f'<p>A: {html.escape(a.recording)}<br>B: {html.escape(b.recording)}</p>',
                f'<h2>metrics</h2><table><tr><th>metric</th><th>A</th><th>B</th><th>B - A</th>'
                f'</tr>{rows}</table>',
                '<h2>parameters that differ (start-up values)</h2>'
                + (f'<table><tr><th>node</th><th>parameter</th><th>A</th><th>B</th></tr>{diffs}'
                   '</table>' if diffs else '<p>none</p>'),
                _topics_html(a, ' of A'), _topics_html(b, ' of B'),
                _parameters_html(a, ' of A'), _parameters_html(b, ' of B')]
    _html(d, 'Flight comparison', sections, [f'A: {p}' for p in a.problems + a.warnings]
          + [f'B: {p}' for p in b.problems + b.warnings])
    return [d / n for n in FIGURES + ('index.html',)]
