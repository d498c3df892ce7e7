"""Figures of an analysis (matplotlib, Agg backend: no display needed) and an HTML page that
embeds them (base64 PNG, so the page is one self-contained file).

Frames: positions are plotted in NED as recorded, with the vertical axis shown as altitude
-z_ned (up) so the 3D view looks the right way up. Units: m, m/s, rad, rad/s.

Files written into the output directory (only these names are ever written):
  single: path3d.png, errors.png, motors.png, index.html
  compare: path3d.png, errors.png, motors.png, index.html (A and B overlaid)
"""
from __future__ import annotations

import base64
import html
import math
from pathlib import Path

import numpy as np

from quad_record.report import COMPARE_METRICS, compare_rows

FIGURES = ('path3d.png', 'errors.png', 'motors.png')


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


def _path3d(ax, s, color=None, label_prefix=''):
    if s.plan is not None and len(s.plan):
        ax.plot(s.plan[:, 1], s.plan[:, 0], -s.plan[:, 2], '--', color='0.6' if color is None else color,
                lw=1, label=f'{label_prefix}plan')
    if len(s.ref):
        ax.plot(s.ref[:, 2], s.ref[:, 1], -s.ref[:, 3], ':', color=color or 'tab:orange', lw=1.2,
                label=f'{label_prefix}setpoint')
    if len(s.odom):
        ax.plot(s.odom[:, 2], s.odom[:, 1], -s.odom[:, 3], '-', color=color or 'tab:blue', lw=1.5,
                label=f'{label_prefix}odometry')


def _finish_3d(ax):
    # metric aspect (a 5 mm altitude wobble must not look like a 1 m climb), with a
    # floor on the vertical extent so a level flight still shows some height
    lims = [ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()]
    ext = [max(hi - lo, 1e-6) for lo, hi in lims]
    horiz = max(ext[0], ext[1])
    if ext[2] < 0.2 * horiz:
        mid = 0.5 * sum(lims[2])
        ax.set_zlim3d(mid - 0.1 * horiz, mid + 0.1 * horiz)
        ext[2] = 0.2 * horiz
    ax.set_box_aspect(ext)
    ax.set_xlabel('East [m]')
    ax.set_ylabel('North [m]')
    ax.set_zlabel('Altitude -z_ned [m]')
    ax.legend(loc='upper left', fontsize=8)


def _save(fig, path: Path):
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    _plt().close(fig)


def _errors_fig(series_list, labels):
    plt = _plt()
    fig, axs = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    for s, lab in zip(series_list, labels):
        e = s.errors
        pre = f'{lab} ' if lab else ''
        if not len(e):
            continue
        t = e[:, 0]
        if len(series_list) == 1:
            for k, ax_name in enumerate('xyz'):
                axs[0].plot(t, e[:, 1 + k], lw=1, label=f'e_{ax_name} (NED)')
        else:
            axs[0].plot(t, np.linalg.norm(e[:, 1:4], axis=1), lw=1, label=f'{pre}|e_p|')
        axs[1].plot(t, e[:, 4], lw=1, label=f'{pre}|e_v|')
        axs[2].plot(t, np.degrees(e[:, 5]), lw=1, label=f'{pre}attitude')
        axs[3].plot(t, np.degrees(e[:, 6]), lw=1, label=f'{pre}yaw')
    axs[0].set_ylabel('position error [m]')
    axs[1].set_ylabel('velocity error [m/s]')
    axs[2].set_ylabel('attitude error [deg]')
    axs[3].set_ylabel('yaw error [deg]')
    axs[3].set_xlabel('time [s]')
    for ax in axs:
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8, loc='upper right')
    return fig


def _motors_fig(series_list, labels):
    plt = _plt()
    fig, ax = plt.subplots(1, 1, figsize=(10, 4.5))
    styles = ['-', '--']
    for j, (s, lab) in enumerate(zip(series_list, labels)):
        m = s.motors
        if not len(m):
            continue
        for k in range(4):
            ax.plot(m[:, 0], m[:, 1 + k], styles[j % 2], lw=1, color=f'C{k}',
                    label=f'{lab + " " if lab else ""}rotor_{k}')
    s0 = series_list[0]
    ax.axhline(s0.rotor_speed_max_radps, color='r', lw=0.8, ls=':', label='max')
    ax.axhline(s0.rotor_speed_min_radps, color='k', lw=0.8, ls=':', label='min')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('commanded rotor speed [rad/s]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=5, loc='lower right')
    return fig


def _html(out: Path, title: str, table_html: str, notes: list[str]):
    parts = [f'<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>',
             '<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}'
             'td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}'
             'td:first-child,th:first-child{text-align:left}img{max-width:100%}</style></head><body>',
             f'<h1>{html.escape(title)}</h1>']
    for n in notes:
        parts.append(f'<p style="color:#a00">{html.escape(n)}</p>')
    parts.append(table_html)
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


def write_report_figures(report, out, overwrite: bool = False) -> list[Path]:
    """Figures of one AnalysisReport into directory ``out`` (created; must not exist unless
    overwrite). Returns the written paths."""
    plt = _plt()
    d = _prepare_dir(out, overwrite)
    s = report.series
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection='3d')
    _path3d(ax, s)
    _finish_3d(ax)
    ax.set_title('path (NED, shown as East / North / altitude)')
    _save(fig, d / 'path3d.png')
    _save(_errors_fig([s], ['']), d / 'errors.png')
    _save(_motors_fig([s], ['']), d / 'motors.png')
    rows = ''.join(f'<tr><td>{html.escape(n)}</td><td>{_fmt(g(report))}</td></tr>'
                   for n, g in COMPARE_METRICS)
    _html(d, f'Flight analysis: {report.recording}', f'<table><tr><th>metric</th><th>value</th></tr>{rows}</table>',
          report.problems + report.warnings)
    return [d / n for n in FIGURES + ('index.html',)]


def write_compare_figures(a, b, out, overwrite: bool = False) -> list[Path]:
    """A vs B overlay figures and a metrics table into ``out``."""
    plt = _plt()
    d = _prepare_dir(out, overwrite)
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection='3d')
    _path3d(ax, a.series, 'tab:blue', 'A ')
    _path3d(ax, b.series, 'tab:red', 'B ')
    _finish_3d(ax)
    ax.set_title('A (blue) vs B (red)')
    _save(fig, d / 'path3d.png')
    _save(_errors_fig([a.series, b.series], ['A', 'B']), d / 'errors.png')
    _save(_motors_fig([a.series, b.series], ['A', 'B']), d / 'motors.png')
    rows = ''.join(f'<tr><td>{html.escape(n)}</td><td>{_fmt(va)}</td><td>{_fmt(vb)}</td><td>{_fmt(df)}</td></tr>'
                   for n, va, vb, df in compare_rows(a, b))
    table = f'<p>A: {html.escape(a.recording)}<br>B: {html.escape(b.recording)}</p>' \
            f'<table><tr><th>metric</th><th>A</th><th>B</th><th>B - A</th></tr>{rows}</table>'
    _html(d, 'Flight comparison', table, [f'A: {p}' for p in a.problems + a.warnings]
          + [f'B: {p}' for p in b.problems + b.warnings])
    return [d / n for n in FIGURES + ('index.html',)]
