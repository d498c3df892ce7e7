#!/usr/bin/env python3
"""Analysis throughput: ``analyze`` (quad_record.analyze) against a raw MCAP read of the
same file, in the same script (a benchmark script, not a test).

The recording is a synthetic lockstep flight shaped like the stack's: per 2 ms step
/clock, odom_ned, odom (ENU copy), imu, setpoint (one-point horizon), motor_speeds, plus
one plan, written with quad_record.bag.BagWriter (uncompressed chunks by default, as
rosbag2 writes; --zstd for compressed). To write ~1 GB quickly the messages are templates
serialized once with quad_ros.conversions, whose stamp and value fields are patched per
step (their byte offsets are found by serializing sentinel values), so every message is a
valid CDR message of its type (the analysis checks it decodes them all).

Measured (each repeated, min / median / max):
  raw_mcap     mcap.reader.make_reader(...).iter_messages(log_time_order=False): the mcap
               library reading every message (seeking reader over the chunk index);
  raw_reader   quad_record.reader.Recording.messages(): the streaming reader analyze uses;
  analyze      quad_record.analyze.analyze_recording (fast decoder, the default);
  analyze_exact  the same with fast_decode=False (rclpy deserialize + conversions), on
               a smaller file (it is ~5-10x slower);
The measurements on one file are interleaved per repeat (raw, reader, analyze, raw, ...),
so load changes on a shared machine affect them alike.
  peak RSS of `analyze --json` in a fresh process on a small and on the full file
               (bounded memory: it must not grow with the file size).

Usage: .venv/bin/python bench/bench_analyze.py [--size-mb 256] [--repeats 2] [--zstd] [--keep DIR]
Writes bench/results/analyze.json and the 'analyze' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import math
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import (fmt_stats, machine_info, md_table, section_header, summarize,  # noqa: E402
                          update_section, write_json)

STEP_NS = 2_000_000
NS = '/quad1'


def _offsets(data: bytes, sentinels) -> list[int]:
    out = []
    for s in sentinels:
        b = struct.pack('<d', s)
        i = data.find(b)
        assert i > 0 and data.find(b, i + 1) < 0, s
        out.append(i)
    return out


def _templates():
    """(name, type, template bytes, [(offset, kind)]) for each per-step topic."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu

    from quad_core.types import MotorCommand, Setpoint, TrajectorySample, VehicleState
    from quad_ros import conversions as conv
    S = [1000.0 + 0.5 * k for k in range(32)]   # distinct sentinels (exact in float64)
    st = VehicleState(np.array(S[0:3]), np.array(S[3:6]), np.array([1.0, 0.0, 0.0, 0.0]),
                      np.zeros(3), np.zeros(4))
    od = serialize_message(conv.state_to_odometry_ned(st, 10 ** 9))
    od_off = _offsets(od, S[0:6])
    enu = serialize_message(conv.state_to_odometry_enu(st, 10 ** 9))
    z3 = np.zeros(3)
    flat = TrajectorySample(0.0, np.array(S[6:9]), np.array(S[9:12]), np.array(S[12:15]), z3, z3,
                            S[15], 0.0, 0.0)
    sp = Setpoint(flat, np.array([1.0, 0.0, 0.0, 0.0]), z3, z3, 0.3, z3, np.zeros(4))
    spb = serialize_message(conv.setpoints_to_trajectory([sp], 10 ** 9, offsets_ns=[0]))
    sp_off = _offsets(spb, S[6:16])
    js = serialize_message(conv.motor_command_to_joint_state(MotorCommand(np.array(S[16:20])), 10 ** 9))
    js_off = _offsets(js, S[16:20])
    imu = Imu()
    imu.header.frame_id = 'base_link'
    imu.header.stamp.sec = 1
    imu.linear_acceleration.z = 9.80665
    imu = serialize_message(imu)
    clk = serialize_message(conv.clock_message(10 ** 9))
    # quaternion offsets: the 4 doubles right after the position (x, y, z, w order)
    q_od = od_off[2] + 8
    q_sp = sp_off[2] + 8
    return {'od': (od, od_off, q_od), 'enu': enu, 'sp': (spb, sp_off, q_sp), 'js': (js, js_off),
            'imu': imu, 'clk': clk}


def write_recording(path: Path, size_mb: float, zstd: bool) -> dict:
    """Write the synthetic flight until the file reaches ~size_mb; returns counts."""
    from quad_record.bag import BagWriter, BagWriterOptions, CompressionType, QosProfile, TopicInfo
    T = _templates()
    topics = [('/clock', 'rosgraph_msgs/msg/Clock'), (f'{NS}/odom_ned', 'nav_msgs/msg/Odometry'),
              (f'{NS}/odom', 'nav_msgs/msg/Odometry'), (f'{NS}/imu', 'sensor_msgs/msg/Imu'),
              (f'{NS}/setpoint', 'trajectory_msgs/msg/MultiDOFJointTrajectory'),
              (f'{NS}/motor_speeds', 'sensor_msgs/msg/JointState'), (f'{NS}/plan', 'nav_msgs/msg/Path')]
    opts = BagWriterOptions(compression=CompressionType.ZSTD if zstd else CompressionType.NONE,
                            overwrite=True)
    per_step = sum(len(x if isinstance(x, bytes) else x[0]) for x in T.values()) + 6 * 31
    n_steps = int(size_mb * 1e6 / per_step)
    stamp = struct.Struct('<iI')
    d3, d4 = struct.Struct('<3d'), struct.Struct('<4d')
    t0 = 10 ** 10
    w = 1.0
    with BagWriter(path, opts) as bag:
        for name, typ in topics:
            q = QosProfile(depth=1, durability='transient_local') if name.endswith('plan') else QosProfile()
            bag.add_topic(TopicInfo(name, typ, (q,)))
        from nav_msgs.msg import Path as PathMsg
        from rclpy.serialization import serialize_message
        plan = PathMsg()
        plan.header.frame_id = 'map'
        bag.write(f'{NS}/plan', serialize_message(plan), t0)
        od, od_off, q_od = T['od']
        spb, sp_off, q_sp = T['sp']
        js, js_off = T['js']
        bod, benu, bsp, bjs, bimu, bclk = (bytearray(x) for x in (od, T['enu'], spb, js, T['imu'], T['clk']))
        chunk = 4096
        for k0 in range(0, n_steps, chunk):
            k = np.arange(k0, min(n_steps, k0 + chunk))
            t = k * STEP_NS * 1e-9
            pr = np.stack([np.cos(w * t), np.sin(w * t), -np.ones_like(t)], axis=1)
            vr = np.stack([-np.sin(w * t), np.cos(w * t), np.zeros_like(t)], axis=1)
            ar = np.stack([-np.cos(w * t), -np.sin(w * t), np.zeros_like(t)], axis=1)
            yaw = np.arctan2(np.sin(w * t), np.cos(w * t))
            e = 0.01 * np.sin(2 * np.pi * np.array([1.3, 0.7, 2.1]) * t[:, None])
            qd = np.stack([np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
            mot = 1800.0 + 100.0 * np.sin(2 * np.pi * 0.5 * t[:, None] + np.arange(4))
            p = pr + e
            for i, kk in enumerate(k.tolist()):
                ts = t0 + kk * STEP_NS
                sec, nsec = divmod(ts, 10 ** 9)
                for b in (bod, benu, bsp, bjs, bimu, bclk):
                    stamp.pack_into(b, 4, sec, nsec)
                d3.pack_into(bod, od_off[0], *p[i])
                d4.pack_into(bod, q_od, *qd[i])
                d3.pack_into(bod, od_off[3], vr[i, 0] * math.cos(yaw[i]) + vr[i, 1] * math.sin(yaw[i]),
                             -vr[i, 0] * math.sin(yaw[i]) + vr[i, 1] * math.cos(yaw[i]), 0.0)
                d3.pack_into(bsp, sp_off[0], *pr[i])
                d4.pack_into(bsp, q_sp, *qd[i])
                d3.pack_into(bsp, sp_off[3], *vr[i])
                d3.pack_into(bsp, sp_off[6], *ar[i])
                struct.pack_into('<d', bsp, sp_off[9], yaw[i])
                d4.pack_into(bjs, js_off[0], *mot[i])
                for name, b in (('/clock', bclk), (f'{NS}/odom_ned', bod), (f'{NS}/odom', benu),
                                (f'{NS}/imu', bimu), (f'{NS}/setpoint', bsp), (f'{NS}/motor_speeds', bjs)):
                    bag.write(name, bytes(b), ts)
        summ = bag.finish()
    return {'steps': n_steps, 'messages': summ.message_count, 'bytes': summ.size_bytes}


def _count_mcap(path):
    from mcap.reader import make_reader
    n = nb = 0
    with open(path, 'rb') as f:
        for _, _, m in make_reader(f).iter_messages(log_time_order=False):
            n += 1
            nb += len(m.data)
    return n, nb


def _count_reader(path):
    from quad_record.reader import Recording
    n = nb = 0
    for m in Recording(path).messages():
        n += 1
        nb += len(m.data)
    return n, nb


def _analyze(path, fast=True):
    from quad_record.analyze import AnalysisOptions, analyze_recording
    r = analyze_recording(path, AnalysisOptions(fast_decode=fast))
    assert r.complete and not r.problems, r.problems
    return r


def _peak_rss_mb(path) -> float:
    """Peak resident memory [MB] of `analyze --json <path>` in a fresh process: VmHWM of
    its own address space (ru_maxrss would carry over this big parent's high-water mark
    through fork + exec)."""
    code = ('import sys; from quad_record.analyze import main; rc = main([sys.argv[1], '
            "'--json']); hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')]; "
            'print(hwm[0].split()[1], file=sys.stderr); sys.exit(rc)')
    r = subprocess.run([sys.executable, '-c', code, str(path)], capture_output=True, text=True,
                       timeout=3600)
    if r.returncode != 0:
        raise RuntimeError(r.stderr)
    return int(r.stderr.strip().splitlines()[-1]) / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--size-mb', type=float, default=256.0, help='size of the big recording (default 256)')
    ap.add_argument('--small-mb', type=float, default=24.0, help='size of the small recording (exact decoder, RSS)')
    ap.add_argument('--repeats', type=int, default=2)
    ap.add_argument('--zstd', action='store_true', help='zstd-compressed chunks')
    ap.add_argument('--keep', metavar='DIR', help='write the recordings here and keep them')
    a = ap.parse_args(argv)
    info = machine_info(extra_packages=('mcap',))
    d = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix='bench_analyze_'))
    d.mkdir(parents=True, exist_ok=True)
    big, small = d / 'big.mcap', d / 'small.mcap'
    t = time.perf_counter()
    gb = write_recording(big, a.size_mb, a.zstd)
    gs = write_recording(small, a.small_mb, a.zstd)
    gen_s = time.perf_counter() - t
    print(f'wrote {gb["bytes"] / 1e6:.0f} MB ({gb["messages"]} messages) and '
          f'{gs["bytes"] / 1e6:.0f} MB in {gen_s:.0f} s', file=sys.stderr)
    res = {'recording': {'big': gb, 'small': gs, 'compression': 'zstd' if a.zstd else 'none',
                         'topics_per_step': 6, 'step_s': STEP_NS * 1e-9}}
    rows = []

    def measure(group, path, n_msgs):
        """Time each (name, fn) of ``group`` ``repeats`` times, interleaved (raw read,
        analyze, raw read, ...) so that a change of machine load hits all of them alike."""
        times = {name: [] for name, _ in group}
        outs = {}
        for _ in range(a.repeats):
            for name, fn in group:
                t0 = time.perf_counter()
                outs[name] = fn(path)
                times[name].append(time.perf_counter() - t0)
        size_mb = os.path.getsize(path) / 1e6
        for name, _ in group:
            s = summarize(times[name])
            thr = {'min': n_msgs / s['max'], 'median': n_msgs / s['median'], 'max': n_msgs / s['min'],
                   'n': s['n']}
            mb = {'min': size_mb / s['max'], 'median': size_mb / s['median'], 'max': size_mb / s['min']}
            res[name] = {'wall_s': s, 'msgs_per_s': thr, 'mb_per_s': mb, 'messages': n_msgs,
                         'file': path.name}
            rows.append([name, path.name, f'{n_msgs}', fmt_stats(s, '{:.2f}'),
                         fmt_stats(thr, '{:.0f}'), f'{mb["median"]:.1f}'])
            print(f'{name}: {thr["median"]:.0f} msg/s (median of {a.repeats})', file=sys.stderr)
        return outs

    n_big = _count_reader(big)[0]
    assert n_big == gb['messages'] == _count_mcap(big)[0]
    n_small = gs['messages']
    outs = measure([('raw_mcap', _count_mcap), ('raw_reader', _count_reader), ('analyze', _analyze)],
                   big, n_big)
    r = outs['analyze']
    res['analyze_check'] = {'exact_matches': r.tracking.matched['exact'],
                            'position_rms_m': r.tracking.position_error_m.rms}
    assert r.tracking.matched['exact'] == gb['steps']
    measure([('raw_mcap_small', _count_mcap), ('analyze_small', _analyze),
             ('analyze_exact_small', lambda p: _analyze(p, fast=False))], small, n_small)
    rss_small, rss_big = _peak_rss_mb(small), _peak_rss_mb(big)
    res['peak_rss_mb'] = {'small': rss_small, 'big': rss_big,
                          'small_file_mb': gs['bytes'] / 1e6, 'big_file_mb': gb['bytes'] / 1e6}
    ratio = res['analyze']['msgs_per_s']['median'] / res['raw_mcap']['msgs_per_s']['median']
    res['analyze_over_raw_mcap'] = ratio
    res['analyze_over_raw_reader'] = (res['analyze']['msgs_per_s']['median']
                                      / res['raw_reader']['msgs_per_s']['median'])
    res['exact_over_fast'] = (res['analyze_exact_small']['msgs_per_s']['median']
                              / res['analyze_small']['msgs_per_s']['median'])
    res['machine'] = info
    out = write_json('analyze', res)
    body = section_header('Analysis throughput (bench/bench_analyze.py)', info)
    body += md_table(['measurement', 'file', 'messages', 'wall s (min / med / max)',
                      'msgs/s (min / med / max)', 'MB/s (med)'], rows) + '\n\n'
    body += (f'- analyze / raw mcap read (same file): {ratio:.2f}x the raw read throughput; '
             f'analyze / quad_record reader: {res["analyze_over_raw_reader"]:.2f}.\n'
             f'- exact decoder (rclpy deserialize + conversions) / fast decoder: '
             f'{res["exact_over_fast"]:.2f}.\n'
             f'- peak RSS of `analyze --json`: {rss_small:.0f} MB on {gs["bytes"] / 1e6:.0f} MB, '
             f'{rss_big:.0f} MB on {gb["bytes"] / 1e6:.0f} MB (bounded: decimated series, '
             'running statistics, one chunk in memory).\n')
    update_section('analyze', body)
    print(f'wrote {out}', file=sys.stderr)
    if not a.keep:
        for p in (big, small):
            p.unlink(missing_ok=True)
        d.rmdir()
    return 0


if __name__ == '__main__':
    sys.exit(main())
