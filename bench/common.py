"""Shared reporting for the benchmark scripts in bench/ (scripts, not tests).

Every benchmark script
  * times repeated runs and reports min / median / max (:func:`summarize`,
    :func:`repeat_timed`),
  * writes ``bench/results/<name>.json`` (:func:`write_json`) with the machine
    and software description of :func:`machine_info`,
  * regenerates its own section of ``BENCHMARKS.md`` between the markers
    ``<!-- bench:<name> -->`` and ``<!-- /bench:<name> -->``
    (:func:`update_section`); sections of other scripts are left untouched, and a
    missing section is appended at the end.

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

_MD_INTRO = """# Benchmarks

Benchmarks are scripts in `bench/`, not timed tests. Each one is run with one
command from the repository root (e.g. `.venv/bin/python bench/bench_rotorpy.py`),
repeats its measurement, reports min / median / max of the repeats, writes
`bench/results/<name>.json` and regenerates its own section below (between the
`<!-- bench:<name> -->` markers; do not edit inside them by hand).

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
    return path
