"""Shared reporting for the benchmark scripts in bench/ (scripts, not tests).

Every benchmark script
  * times repeated runs and reports min / median / max (:func:`summarize`,
    :func:`repeat_timed`),
  * writes ``bench/results/<name>.json`` (:func:`write_json`) with the machine
    and software description of :func:`machine_info`,
  * regenerates its own section of ``BENCHMARKS.md`` between the markers
    ``<!-- bench:<name> -->`` and ``<!-- /bench:<name> -->``
    (:func:`update_section`); sections of other scripts are left untouched, and a
    missing section is appended at the end. Updating a section also regenerates
    the summary table of ``README.md`` (between ``<!-- bench:summary -->`` and
    ``<!-- /bench:summary -->``) from bench/results/*.json (:func:`update_readme`;
    ``bench/update_readme.py`` does it by hand).

Performance claims in BENCHMARKS.md are ratios measured in one run on one
machine; :func:`section_header` states machine, versions, command and date.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
REPO_DIR = BENCH_DIR.parent
RESULTS_DIR = BENCH_DIR / 'results'
BENCHMARKS_MD = REPO_DIR / 'BENCHMARKS.md'
README_MD = REPO_DIR / 'README.md'
README_SECTION = 'summary'      # README.md's <!-- bench:summary --> section

_MD_INTRO = """# Benchmarks

Benchmarks are scripts in `bench/`, not timed tests. Each one is run with one
command from the repository root (e.g. `.venv/bin/python bench/bench_rotorpy.py`),
repeats its measurement, reports min / median / max of the repeats, writes
`bench/results/<name>.json` and regenerates its own section below (between the
`<!-- bench:<name> -->` markers; do not edit inside them by hand). The summary table
of README.md is regenerated from the same results files at the same time.

Performance claims are ratios measured in one run on the machine named in each
section; absolute times depend on that machine and on its load during the run.
RotorPy 3.0.0, the baseline, comes with the `test` extra (`scripts/setup.sh` installs
it; the tests cross-check the dynamics against it too); the `bench` extra adds py-spy
for `bench_ros_loop.py --pyspy`.
"""


# ---------------------------------------------------------------------------
# statistics and timing
# ---------------------------------------------------------------------------

def summarize(values) -> dict:
    """min / median / max / n of a sequence of numbers (NaN-free)."""
    v = [float(x) for x in values]
    if not v:
        raise ValueError('summarize needs at least one value')
    return {'min': min(v), 'median': statistics.median(v), 'max': max(v), 'n': len(v)}


def repeat_timed(fn, repeats: int, warmup: int = 0) -> tuple[dict, list]:
    """Call fn() ``warmup`` + ``repeats`` times; returns (summary of the wall times
    [s] of the timed calls, list of fn's return values of the timed calls)."""
    for _ in range(warmup):
        fn()
    times, outs = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        outs.append(fn())
        times.append(time.perf_counter() - t0)
    return summarize(times), outs


def fmt_stats(s: dict, fmt: str = '{:.3g}', scale: float = 1.0, sep: str = ' / ') -> str:
    """'min / median / max' of a :func:`summarize` dict, each value times scale."""
    return sep.join(fmt.format(s[k] * scale) for k in ('min', 'median', 'max'))


# ---------------------------------------------------------------------------
# machine / software description
# ---------------------------------------------------------------------------

def _cpu_model() -> str:
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as f:
            for line in f:
                if line.lower().startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version
        return version(module)
    except Exception:       # not installed
        return None


def _git(*args) -> str | None:
    try:
        r = subprocess.run(['git', *args], cwd=REPO_DIR, capture_output=True, text=True,
                           timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def machine_info(extra_packages=('rotorpy',)) -> dict:
    """Machine, OS, interpreter and package versions, git commit, load and date."""
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    commit = _git('rev-parse', '--short', 'HEAD')
    dirty = _git('status', '--porcelain', '--untracked-files=no')
    info = {
        'date_utc': _dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
        'cpu': _cpu_model(),
        'cpu_count': os.cpu_count(),
        'machine': platform.machine(),
        'os': f'{platform.system()} {platform.release()}',
        'python': platform.python_version(),
        'numpy': _version('numpy'),
        'scipy': _version('scipy'),
        'git_commit': None if commit is None else commit + ('+dirty' if dirty else ''),
        'loadavg_1_5_15': load,
    }
    for p in extra_packages:
        info[p] = _version(p)
    return info


def command_line() -> str:
    """The command that ran this script, relative to the repository root."""
    try:
        script = Path(sys.argv[0]).resolve().relative_to(REPO_DIR)
    except ValueError:
        script = Path(sys.argv[0])
    return ' '.join(['.venv/bin/python', str(script), *sys.argv[1:]])


def section_header(title: str, info: dict, command: str | None = None) -> str:
    """Markdown heading and the 'how / where / when' lines of a section, ending with
    a blank line (so a table or paragraph can follow directly)."""
    pk = ', '.join(f'{k} {info[k]}' for k in ('python', 'numpy', 'scipy', 'rotorpy')
                   if info.get(k))
    load = info.get('loadavg_1_5_15')
    load_s = (' (load average at start ' + ' / '.join(f'{x:.2f}' for x in load) + ')'
              ) if load else ''
    lines = [f'## {title}', '',
             f'- Command: `{command or command_line()}`',
             f'- Date: {info["date_utc"]}, git {info.get("git_commit") or "unknown"}',
             f'- Machine: {info["cpu"]}, {info["cpu_count"]} cores, {info["os"]}{load_s}',
             f'- Software: {pk}']
    return '\n'.join(lines) + '\n\n'


# ---------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------

def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, 'tolist'):                 # numpy scalars and arrays
        return _jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


def write_json(name: str, data: dict, path: str | Path | None = None) -> Path:
    """Write ``data`` to bench/results/<name>.json (or ``path``); returns the path."""
    out = Path(path) if path is not None else RESULTS_DIR / f'{name}.json'
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + '.tmp')
    tmp.write_text(json.dumps(_jsonable(data), indent=2) + '\n', encoding='utf-8')
    os.replace(tmp, out)
    return out


def md_table(headers, rows, align=None) -> str:
    """A GitHub markdown table; align: string of 'l' / 'r' per column."""
    align = align or 'l' + 'r' * (len(headers) - 1)
    sep = ['---:' if a == 'r' else ':---' for a in align]
    out = ['| ' + ' | '.join(str(h) for h in headers) + ' |', '| ' + ' | '.join(sep) + ' |']
    for r in rows:
        out.append('| ' + ' | '.join(str(c) for c in r) + ' |')
    return '\n'.join(out)


@contextlib.contextmanager
def _locked(path: Path):
    # Several bench scripts may finish at the same time: serialise the
    # read-modify-write of BENCHMARKS.md with a lock on its directory (no lock file).
    fd = os.open(path.resolve().parent, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def markers(name: str) -> tuple[str, str]:
    if not re.fullmatch(r'[A-Za-z0-9_.-]+', name):
        raise ValueError(f'section name must be [A-Za-z0-9_.-]+, got {name!r}')
    return f'<!-- bench:{name} -->', f'<!-- /bench:{name} -->'


def update_section(name: str, body_md: str, md_path: str | Path | None = None) -> Path:
    """Replace the text between the markers of section ``name`` in BENCHMARKS.md
    with ``body_md`` (created with an introduction if the file does not exist;
    the section is appended if its markers are missing). Returns the file path."""
    path = Path(md_path) if md_path is not None else BENCHMARKS_MD
    begin, end = markers(name)
    block = f'{begin}\n{body_md.strip()}\n{end}'
    with _locked(path):
        text = path.read_text(encoding='utf-8') if path.exists() else _MD_INTRO
        i, j = text.find(begin), text.find(end)
        if i >= 0 and j > i:
            text = text[:i] + block + text[j + len(end):]
        else:
            text = text.rstrip('\n') + '\n\n' + block + '\n'
        tmp = path.with_name(path.name + '.tmp')
        tmp.write_text(text, encoding='utf-8')
        os.replace(tmp, path)
    if md_path is None:
        # The README's summary follows BENCHMARKS.md: both change in the same step,
        # from the results this script has just written. A summary that cannot be
        # made must not cost the measurement: warn (test_docs fails on a stale one).
        try:
            update_readme()
        except Exception as e:       # noqa: BLE001 -- report and go on
            print(f'warning: README.md benchmark summary not updated: {e!r} '
                  '(run .venv/bin/python bench/update_readme.py)', file=sys.stderr)
    return path


# ---------------------------------------------------------------------------
# README.md summary table (generated from bench/results/*.json)
# ---------------------------------------------------------------------------
# Generated rather than checked: the README's figures were copied by hand and
# drifted from BENCHMARKS.md; made from the same JSON files as BENCHMARKS.md and
# rewritten whenever a bench script updates its section, they cannot drift, and
# test/test_docs.py fails when README.md is not what render_readme_summary() gives.
# The goals are issue 8's (the same numbers the bench scripts judge against).

def result_info(data: dict) -> dict:
    """The machine_info() dict of a results file ('machine', or 'info' in older ones)."""
    return data.get('machine') or data.get('info') or {}


def load_results(name: str, results_dir: str | Path | None = None) -> dict | None:
    """bench/results/<name>.json, or None when that benchmark has not been run."""
    path = Path(results_dir or RESULTS_DIR) / f'{name}.json'
    if not path.exists():
        return None
    return json.loads(path.read_text(encoding='utf-8'))


def _sci(x: float) -> str:
    """1.3e-07 -> '1.3e-7'."""
    return re.sub(r'e([+-])0*(\d)', lambda m: 'e' + m.group(1).replace('+', '') + m.group(2),
                  f'{x:.1e}')


def _hz(dt_s: float) -> str:
    f = 1.0 / dt_s
    return f'{f / 1000:g} kHz' if f >= 1000 else f'{f:g} Hz'


def _row_tracking(d):
    cases = d['cases']
    ratios = [cases[c][k]['ratio_to_A'] for c in cases for k in ('B', 'C')]
    trajs = list(dict.fromkeys(c.split('/')[0] for c in cases))
    met = all(r <= 0.1 for r in ratios)
    return (f'tracking RMS vs RotorPy ({", ".join(trajs)}; rotor drag on/off)',
            f'{_sci(min(ratios))} .. {_sci(max(ratios))} of RotorPy\'s',
            '<= 0.1: ' + ('met' if met else 'NOT met'))


def _row_sim_speed(d):
    full = d['timing']['ours_full']['speedup_vs_rotorpy']
    pre = d['timing']['ours_no_planner']['speedup_vs_rotorpy']
    return (f'closed-loop sim speed ({_hz(d["ours_dt_phys_s"])} RK4 / '
            f'{_hz(d["ours_dt_ctrl_s"])} control) vs RotorPy\'s {_hz(d["rotorpy_dt_s"])} loop',
            f'{full:.1f}x (setpoints precomputed: {pre:.1f}x)',
            '>= 10x: ' + ('met' if full >= 10 else 'NOT met'))


def _row_ros_loop(label, case):
    def row(d):
        r = d['ratios'][case]
        pr = r['per_repeat']
        return (label, f'{r["median_ratio"]:.2f}x (repeats {min(pr):.2f}-{max(pr):.2f}x)',
                '<= 1.5x: ' + ('met' if r['median_ratio'] <= 1.5 else 'NOT met'))
    return row


def _row_recorder(d):
    r, ceiling = d['ratio_saturated_over_raw'], d['ratio_ceiling_over_raw']
    goal = '>= 0.5x: ' + ('met' if r >= 0.5 else 'NOT met')
    if r < 0.5 and ceiling < 0.5:
        goal += f'; the goal is above rclpy\'s ceiling here, the recorder reaches ' \
                f'{d["ratio_saturated_over_ceiling"]:.2f} of that ceiling'
    return ('recorder through ROS (saturated) vs the raw MCAP writer',
            f'{r:.2f}x (a do-nothing rclpy subscriber: {ceiling:.2f}x)', goal)


def _row_analyze(d):
    rss = d['peak_rss_mb']
    return ('analysis vs a raw MCAP read',
            f'{d["analyze_over_raw_mcap"]:.2f}x, {rss["big"]:.0f} MB peak on a '
            f'{rss["big_file_mb"]:.0f} MB file', 'reported')


#: (results file, row function) of each row of the README summary, in order.
README_ROWS = (
    ('rotorpy', _row_tracking),
    ('sim_speed', _row_sim_speed),
    ('ros_loop', _row_ros_loop('ROS lockstep cycle, one process per node, vs a 4-process '
                               'ping-pong', 'graph processes')),
    ('ros_loop', _row_ros_loop('the same, all nodes composed in one process',
                               'graph composed')),
    ('recorder', _row_recorder),
    ('analyze', _row_analyze),
)


def render_readme_summary(results_dir: str | Path | None = None) -> str:
    """The README's benchmark summary (markdown, without the markers) from the
    results files: one row per :data:`README_ROWS` entry, with the date of its run."""
    rows, infos = [], []
    for name, fn in README_ROWS:
        d = load_results(name, results_dir)
        if d is None:
            rows.append([f'`bench/results/{name}.json`', 'not run', '', ''])
            continue
        info = result_info(d)
        infos.append(info)
        bench, result, goal = fn(d)
        rows.append([bench, result, goal, info.get('date_utc', '?')[:10]])
    machines = sorted({f'{i.get("cpu_count")}-core {i.get("cpu")}, {i.get("os")}'
                       for i in infos})
    dates = sorted({i.get('date_utc', '?')[:10] for i in infos})
    when = dates[0] if len(dates) == 1 else f'{dates[0]} .. {dates[-1]}'
    intro = (f'Where things stand (runs of {when} on {"; ".join(machines) or "no machine"}; '
             'details and commands in BENCHMARKS.md). This table is generated from '
             '`bench/results/*.json` whenever a bench script updates BENCHMARKS.md; do not '
             'edit it by hand (`bench/update_readme.py` regenerates it):')
    table = md_table(['benchmark', 'result', 'goal', 'run (UTC)'], rows, align='llll')
    return intro + '\n\n' + table + '\n'


def update_readme(readme_path: str | Path | None = None,
                  results_dir: str | Path | None = None) -> Path:
    """Replace README.md's summary section with :func:`render_readme_summary`.
    Raises ValueError when the README has no summary markers (nothing is appended)."""
    path = Path(readme_path) if readme_path is not None else README_MD
    begin, end = markers(README_SECTION)
    body = render_readme_summary(results_dir)
    with _locked(path):
        text = path.read_text(encoding='utf-8')
        i, j = text.find(begin), text.find(end)
        if i < 0 or j < i:
            raise ValueError(f'{path} has no {begin} ... {end} section')
        new = text[:i] + f'{begin}\n{body.strip()}\n{end}' + text[j + len(end):]
        if new != text:
            tmp = path.with_name(path.name + '.tmp')
            tmp.write_text(new, encoding='utf-8')
            os.replace(tmp, path)
    return path
