#!/usr/bin/env python3
"""Mission wall time: ``quad-flight`` end to end against its own start-up floor, in one
script (issue 14: test_mission.py asserted the default mission's wall time < 60 s; a wall
time is a benchmark on a shared machine, not a test, so it is measured here).

Cases, each a fresh ``quad-flight`` process in a fresh directory and its own ROS domain
(localhost discovery), repeats interleaved (floor, mission, mission, floor, ...), so a
change of the shared machine's load hits both alike:

* floor    ``quad-flight --scenario <default> --duration 0.1 --no-figures``: every node
           process started, the start gate, 0.1 s of flight, the shutdown and the analysis
           of a tiny recording: the fixed cost of any run (the baseline).
* mission  ``quad-flight`` (the default scenario for its full duration, figures on): what
           ``bash scripts/fly.sh`` runs once the set-up is done.

Reported: wall time [s] min / median / max, mission / floor (medians and per repeat), the
flight's real-time factor beyond the floor ((duration - 0.1 s) / (mission - floor),
medians) and the bound the test used to assert, mission wall < 60 s.

Usage: .venv/bin/python bench/bench_mission.py [--repeats 3] [--no-md]
Writes bench/results/mission.json and the 'mission' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_ros_loop import VENV_BIN, open_monitor, ros_env  # noqa: E402
from bench.common import (fmt_stats, machine_info, md_table, section_header, summarize,  # noqa: E402
                          update_section, write_json)

FLOOR_S = 0.1                 # sim duration of the floor run
GOAL_WALL_S = 60.0            # the bound test_mission.py asserted (issue 14: moved here)


def quad_flight(args: list[str], timeout_s: float = 600.0) -> dict:
    """One ``quad-flight`` run in a fresh directory and ROS domain: wall time [s], exit
    status, the domain, the last stderr lines on a failure."""
    domain, mon = open_monitor()
    mon.close()
    work = Path(tempfile.mkdtemp(prefix='bench_mission_'))
    try:
        t0 = time.monotonic()
        p = subprocess.run([str(VENV_BIN / 'quad-flight'), *args], cwd=work,
                           env=ros_env(domain), capture_output=True, text=True,
                           timeout=timeout_s)
        wall = time.monotonic() - t0
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if p.returncode != 0:
        raise RuntimeError(f'quad-flight {" ".join(args)} exited {p.returncode}:\n'
                           + p.stderr[-2000:])
    return {'wall_s': wall, 'domain': domain}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--no-md', action='store_true', help='do not update BENCHMARKS.md')
    a = ap.parse_args(argv)

    from quad_mission.scenarios import DEFAULT_SCENARIO, load_scenario
    scenario = DEFAULT_SCENARIO
    duration_s = float(load_scenario(scenario).duration_s)
    info = machine_info(extra_packages=('rclpy',))
    cases = [('floor', ['--scenario', scenario, '--duration', str(FLOOR_S), '--name', 'floor',
                        '--no-figures']),
             ('mission', ['--name', 'mission'])]
    runs = {name: [] for name, _ in cases}
    loads = []
    t0 = time.monotonic()
    for r in range(a.repeats):
        for name, args in (cases if r % 2 == 0 else cases[::-1]):
            res = quad_flight(args)
            res['loadavg_1'] = os.getloadavg()[0]
            loads.append(res['loadavg_1'])
            runs[name].append(res)
            print(f'[{r + 1}/{a.repeats}] {name}: {res["wall_s"]:.1f} s wall', file=sys.stderr)
    total = time.monotonic() - t0

    floor = summarize([x['wall_s'] for x in runs['floor']])
    mission = summarize([x['wall_s'] for x in runs['mission']])
    per_repeat = [m['wall_s'] / f['wall_s'] for f, m in zip(runs['floor'], runs['mission'])]
    flight_wall = mission['median'] - floor['median']
    rtf = (duration_s - FLOOR_S) / flight_wall if flight_wall > 0 else float('inf')
    ratio = mission['median'] / floor['median']
    met = mission['max'] < GOAL_WALL_S
    data = {'machine': info, 'scenario': scenario, 'duration_s': duration_s,
            'floor_duration_s': FLOOR_S, 'repeats': a.repeats, 'runs': runs,
            'floor_wall_s': floor, 'mission_wall_s': mission,
            'mission_over_floor': ratio, 'mission_over_floor_per_repeat': per_repeat,
            'flight_real_time_factor': rtf, 'goal_wall_s': GOAL_WALL_S, 'goal_met': met,
            'total_s': total}
    out = write_json('mission', data)

    rows = [['floor (--duration 0.1, no figures)', fmt_stats(floor, '{:.1f}'), '1.00', ''],
            [f'mission ({scenario}, {duration_s:g} s, figures)', fmt_stats(mission, '{:.1f}'),
             f'{ratio:.2f} ({min(per_repeat):.2f}-{max(per_repeat):.2f})',
             f'< {GOAL_WALL_S:.0f} s: ' + ('met' if met else 'NOT met')]]
    body = section_header('Mission wall time: quad-flight end to end vs its start-up floor',
                          info)
    body += (f'`quad-flight` as `bash scripts/fly.sh` runs it, {a.repeats} repeats '
             'interleaved, each a fresh process tree in its own ROS domain and directory. '
             f'floor = the default scenario flown for {FLOOR_S:g} s without figures (start-up, '
             'start gate, shutdown, analysis: the fixed cost of any run). 1-minute load '
             f'average during the runs {min(loads):.1f}-{max(loads):.1f} on '
             f'{info["cpu_count"]} cores. Whole script: {total:.0f} s wall.\n\n')
    body += md_table(['case', 'wall [s] min / med / max', 'x floor (per repeat)',
                      'goal (was a test)'], rows)
    body += (f'\n\n- The flight itself, beyond the floor: {duration_s - FLOOR_S:g} s of sim '
             f'time in {flight_wall:.1f} s of wall time (medians), real-time factor '
             f'{rtf:.2f}.\n- The goal is the bound test_mission.py used to assert on every '
             'run (issue 14: wall-time checks are benchmarks, not tests).\n')
    if not a.no_md:
        update_section('mission', body)
    print(body)
    print(f'wrote {out}' + ('' if a.no_md else ' and BENCHMARKS.md'), file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
