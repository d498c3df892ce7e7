"""Flight analysis of a recording (``analyze`` CLI): one streaming pass, bounded memory.

Usage::

    analyze RUN.mcap                       # text summary on stdout
    analyze RUN_DIR --json                 # rosbag2 directory, JSON on stdout
    analyze RUN.mcap -o figs/              # + PNG figures and figs/index.html
    analyze A.mcap --compare B.mcap -o cmp/   # A vs B table and overlay plots

What is measured
----------------
* Per topic: message count, rate, largest gap and the number of gaps longer than twice the
  nominal period (the median positive interval), on the MCAP log time (the recorder's
  receive time: sim time when it ran with use_sim_time, else the wall clock; the report
  says which).
* Tracking, on the vehicle's ``odom_ned`` (nav_msgs/Odometry map_ned -> base_link_frd)
  against its ``setpoint`` (trajectory_msgs/MultiDOFJointTrajectory): position error
  e_p = p - p_ref (NED, m), velocity error e_v = R_ned_frd v_frd - v_ref (NED, m/s), attitude
  error angle(q_ned_frd, q_ned_frd_des) (rad) and yaw error wrap(yaw(q_ned_frd) - yaw_des)
  (rad, yaw_des = the setpoint's flat output yaw): RMS, max |.| and mean per axis and of
  the norm.
* Motor saturation: fraction of ``motor_speeds`` commands at the vehicle's rotor speed
  max / min (within ``--sat-tol`` of the range).
* Ground contacts and crashes from odometry (see :class:`GroundMonitor`).
* Real-time factor: sim time span (/clock) over wall time span (see :class:`TimingMonitor`).

Matching setpoints to odometry
------------------------------
Each setpoint message (a horizon, quad_ros.conversions encoding) contributes points at
``header.stamp + time_from_start`` (integer ns).
The reference timeline holds, for each time, the point of the newest message (by header
stamp) covering it: a message replaces the points of older messages from its first point on
(a new horizon supersedes the old plan's tail). For an odometry message stamped t:

1. ``exact``: a reference point at exactly t (lockstep simulation: the planner samples the
   trajectory at the odometry stamp) is used as is;
2. ``interp``: else, if points a < t < b exist with b - a <= 2 * tolerance, p, v, a, yaw are
   interpolated linearly and the quaternion normalised-linearly (short way round);
3. ``nearest``: else the nearest point within ``--match-tolerance`` (default 0.05 s);
4. otherwise the odometry sample counts as ``unmatched``.

An odometry sample is resolved once a setpoint message stamped at or after t has been read
(so later-arriving messages of the same time are used), or 1 s of stamps later, or at the end.
(The controller node instead takes the most recently *received* horizon covering t; in
lockstep both give the same point. ``replay --controller-in-the-loop`` uses the node's rule.)

Decoding: the stack messages are read straight from their CDR bytes (:class:`FastDecoder`
through quad_ros.cdr, about 10x faster than rclpy deserialization), with the validation of
quad_ros.conversions;
``--exact-decoder`` decodes with rclpy + quad_ros.conversions instead (same results).
Messages either decoder rejects are counted per topic and make the report partial.

Exit codes: 0 complete; 1 nothing could be analysed (bad path, not MCAP, empty, corrupt,
output dir exists...); 2 bad command line (also an option value out of range); 3 partial
results (truncated recording, or stack topics whose type cannot be decoded) — the report is
still printed. Errors are one line on stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from quad_record.metrics import (JSON_SCHEMA, AnalysisOptions, AnalysisReport, jsonable,
                                 analyze_recording)
from quad_record.reader import RecordingError
from quad_record.report import JSON_COMPARE_SCHEMA, compare_rows, format_compare, format_report

__all__ = ['AnalysisOptions', 'AnalysisReport', 'analyze_recording', 'format_report',
           'format_compare', 'main']


EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_PARTIAL = 0, 1, 2, 3

# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='analyze', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog='Exit codes: 0 complete, 1 error, 2 usage, 3 partial results.')
    p.add_argument('recording', help='MCAP file or rosbag2 directory (metadata.yaml + *.mcap)')
    p.add_argument('--compare', metavar='B', help='second recording: A vs B table and overlays')
    p.add_argument('--json', action='store_true', help='print the report as JSON (schema '
                   f'{JSON_SCHEMA}; with --compare {JSON_COMPARE_SCHEMA})')
    p.add_argument('-o', '--out', metavar='DIR', help='write PNG figures and index.html into DIR '
                   '(must not exist, unless --overwrite)')
    p.add_argument('--overwrite', action='store_true', help='allow an existing --out directory '
                   '(its figure files are replaced, nothing else is touched)')
    p.add_argument('--namespace', help='vehicle namespace (default: the only one in the recording)')
    p.add_argument('--vehicle', default='crazyflie', help="vehicle name or YAML for the rotor "
                   "speed limits (default crazyflie); 'infer' = observed extremes")
    p.add_argument('--rotor-max', type=float, metavar='RADPS', help='override rotor speed max [rad/s]')
    p.add_argument('--rotor-min', type=float, metavar='RADPS', help='override rotor speed min [rad/s]')
    p.add_argument('--sat-tol', type=float, default=0.005, help='saturation band, fraction of '
                   'the speed range (default 0.005)')
    p.add_argument('--match-tolerance', type=float, default=0.05, metavar='S',
                   help='setpoint/odometry matching tolerance [s] (default 0.05)')
    p.add_argument('--contact-height', type=float, default=0.01, metavar='M',
                   help='ground contact when z_ned >= -M (default 0.01)')
    p.add_argument('--crash-speed', type=float, default=1.0, metavar='MPS',
                   help='touchdown speed above which a contact is a crash (default 1.0)')
    p.add_argument('--crash-tilt', type=float, default=60.0, metavar='DEG',
                   help='tilt on the ground above which a contact is a crash (default 60)')
    p.add_argument('--progress', action='store_true', default=None,
                   help='progress bar on stderr even when it is not a terminal')
    p.add_argument('--exact-decoder', action='store_true',
                   help='decode with rclpy + quad_ros.conversions (slower) instead of the fast decoder')
    return p


class _Usage(Exception):
    """A bad option value argparse cannot see: exit 2 (usage), one line."""


def _opts(a) -> AnalysisOptions:
    for name in ('sat_tol', 'match_tolerance', 'contact_height', 'crash_speed', 'crash_tilt'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0):
            raise _Usage(f'--{name.replace("_", "-")}: must be a finite number >= 0, got {v:g}')
    return AnalysisOptions(a.vehicle, a.rotor_min, a.rotor_max, a.sat_tol, a.match_tolerance,
                           a.namespace, a.contact_height, a.crash_speed, a.crash_tilt,
                           progress=a.progress, fast_decode=not a.exact_decoder)


def _check_out(out: str | None, overwrite: bool):
    if out is None:
        return
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise RecordingError('bad_option', p, 'exists and is a file, not a directory for the '
                             'figures (choose another -o)')
    if p.exists() and not overwrite:
        raise RecordingError('bad_option', p, 'output directory exists (use --overwrite or another -o)')


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        from quad_core.vehicle import VehicleConfigError
        try:
            opts = _opts(args)
            _check_out(args.out, args.overwrite)
            a = analyze_recording(args.recording, opts, label='A' if args.compare else '')
            b = analyze_recording(args.compare, opts, label='B') if args.compare else None
        except VehicleConfigError as e:
            raise RecordingError('bad_option', '--vehicle', str(e)) from None
        if b is None:
            text = json.dumps(a.to_dict(), indent=2) if args.json else format_report(a)
        elif args.json:
            doc = {'schema': JSON_COMPARE_SCHEMA, 'a': a.to_dict(), 'b': b.to_dict(),
                   'diff': {n: d for n, _, _, d in compare_rows(a, b)}}
            text = json.dumps(jsonable(doc), indent=2)
        else:
            text = format_compare(a, b)
        try:
            print(text)
            sys.stdout.flush()
        except BrokenPipeError:
            # stdout closed early (| head): not an error; the figures are still written
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        if args.out:
            from quad_record import plots
            try:
                if b is None:
                    plots.write_report_figures(a, args.out, overwrite=args.overwrite)
                else:
                    plots.write_compare_figures(a, b, args.out, overwrite=args.overwrite)
            except OSError as e:
                raise RecordingError('bad_option', args.out, f'cannot write figures ({e.strerror or e})') from None
    except _Usage as e:
        print(f'analyze: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    except RecordingError as e:
        print(f'analyze: error: {e}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print('analyze: interrupted', file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001  last resort: one line, never a traceback
        if os.environ.get('QUAD_DEBUG'):
            raise
        print(f'analyze: error: unexpected {type(e).__name__}: {e} (QUAD_DEBUG=1 shows the traceback)',
              file=sys.stderr)
        return EXIT_ERROR
    problems = [('A: ' if b else '') + p for p in a.problems] + ([f'B: {p}' for p in b.problems] if b else [])
    if problems:
        more = f' (+{len(problems) - 1} more, see the report)' if len(problems) > 1 else ''
        print(f'analyze: warning: partial results: {problems[0]}{more}', file=sys.stderr)
        return EXIT_PARTIAL
    return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
