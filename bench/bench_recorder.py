#!/usr/bin/env python3
"""Recorder throughput: quad_record.recorder_node through ROS against the raw writers, in
one script (issue 8, benchmark 4; a script, not a test).

Payloads: the stack's per-cycle messages, serialized once with rclpy from
quad_ros.conversions (Odometry NED ``/odom_ned``, Odometry ENU ``/odom``, ``/imu``,
``/clock``, JointState ``/motor_speeds``), in the stack's mix: per 1 ms tick odom_ned, odom,
imu, clock, and motor_speeds every second tick (4.5 messages per ms at full rate).

Measured, repeats interleaved (raw, raw, ROS, ROS, raw, ...):

* raw BagWriter   quad_record.bag.BagWriter.write of the mix, zstd (the recorder's default
                  compression) and uncompressed: messages/s and CPU per message (process
                  time of this process).
* raw mcap        mcap.writer.Writer.add_message with BagWriter's settings (chunk size,
                  compression, indexes, CRCs): the library underneath.
* ROS saturated   the ``recorder`` console script in its own process (use_sim_time, zstd,
                  explicit topic list) and a publisher process sending the pre-serialized
                  payloads (Publisher.publish(bytes)) with the simulator's QoS as fast as
                  it can for a fixed time. Rate = messages in the file / (first publish ..
                  the recorder going idle); CPU per message = the recorder process's CPU
                  time (all threads, schedstat) / messages recorded; loss = published - in
                  the file, per topic.
* ROS ceiling     the saturated run with the recorder replaced by raw subscriptions that
                  only count (same topics, QoS and executor loop): what rclpy and Fast DDS
                  let any Python recorder take on this machine.
* ROS full rate   the same at the stack's full rates (1 kHz odom_ned + odom + imu + /clock,
                  500 Hz motor_speeds) for a fixed time: the count per topic in the file
                  must equal the count published (zero loss); recorder CPU load.

Usage: .venv/bin/python bench/bench_recorder.py [--repeats 3] [--seconds 3]
Writes bench/results/recorder.json and the 'recorder' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_ros_loop import (VENV_BIN, Child, _instrument_result, open_monitor,  # noqa: E402
                                  ros_env, thread_cpu_ns)
from bench.common import (fmt_stats, machine_info, md_table, section_header, summarize,  # noqa: E402
                          update_section, write_json)

NS = 1_000_000_000
TICK_NS = 1_000_000                      # 1 kHz state rate
#: (topic, type, qos name in quad_ros.qos, every n-th tick)
TOPICS = (('/odom_ned', 'nav_msgs/msg/Odometry', 'STATE_QOS', 1),
          ('/odom', 'nav_msgs/msg/Odometry', 'STATE_QOS', 1),
          ('/imu', 'sensor_msgs/msg/Imu', 'STATE_QOS', 1),
          ('/clock', 'rosgraph_msgs/msg/Clock', 'CLOCK_PUB_QOS', 1),
          ('/motor_speeds', 'sensor_msgs/msg/JointState', 'COMMAND_QOS', 2))
FULL_RATE_MSGS_PER_S = sum(1000 / t[3] for t in TOPICS)


def payloads() -> dict:
    """{topic: serialized CDR bytes} of the stack's messages (hover state, real sizes)."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from quad_core.types import MotorCommand, VehicleState
    from quad_core.vehicle import load_vehicle
    from quad_ros import conversions as conv
    w = load_vehicle('crazyflie').hover_rotor_speed_radps
    st = VehicleState.at_rest((1.0, 0.0, -1.0), 0.3, (w, w, w, w))
    return {'/odom_ned': serialize_message(conv.state_to_odometry_ned(st, NS)),
            '/odom': serialize_message(conv.state_to_odometry_enu(st, NS)),
            '/imu': serialize_message(conv.imu_message(NS, np.zeros(3), np.array([0, 0, -9.80665]))),
            '/clock': serialize_message(conv.clock_message(NS)),
            '/motor_speeds': serialize_message(conv.motor_command_to_joint_state(
                MotorCommand(np.array([w, w, w, w])), NS))}


def _stamp(buf: bytearray, t_ns: int):
    """Patch the header stamp (or the Clock time): both are the first field after the
    4-byte CDR encapsulation header."""
    struct.pack_into('<iI', buf, 4, *divmod(t_ns, NS))


def _mix(n_msgs: int):
    """(topic, tick) of the first n_msgs messages of the stack's mix."""
    out, k = [], 0
    while len(out) < n_msgs:
        for topic, _, _, every in TOPICS:
            if k % every == 0:
                out.append((topic, k))
        k += 1
    return out[:n_msgs]


# ===========================================================================
# raw writers
# ===========================================================================

def raw_bagwriter(path: Path, n_msgs: int, compression: str) -> dict:
    from quad_record.bag import BagWriter, BagWriterOptions, CompressionType, QosProfile, TopicInfo
    pl = {k: bytearray(v) for k, v in payloads().items()}
    comp = CompressionType.ZSTD if compression == 'zstd' else CompressionType.NONE
    mix = _mix(n_msgs)
    c0, t0 = time.process_time(), time.perf_counter()
    with BagWriter(path, BagWriterOptions(compression=comp, overwrite=True)) as bag:
        for topic, typ, _, _ in TOPICS:
            bag.add_topic(TopicInfo(topic, typ, (QosProfile(),)))
        t1 = time.perf_counter()
        for topic, k in mix:
            b = pl[topic]
            t = 10 * NS + k * TICK_NS
            _stamp(b, t)
            bag.write(topic, bytes(b), t, t)
        t2 = time.perf_counter()
    t3, p3 = time.perf_counter(), time.process_time()
    return {'messages': n_msgs, 'write_s': t2 - t1, 'total_s': t3 - t0, 'cpu_s': p3 - c0,
            'msgs_per_s': n_msgs / (t3 - t0), 'cpu_us_per_msg': (p3 - c0) / n_msgs * 1e6,
            'bytes': path.stat().st_size}


def raw_mcap(path: Path, n_msgs: int, compression: str) -> dict:
    """mcap's Writer with BagWriter's settings; schemas/channels registered directly."""
    from mcap.writer import CompressionType, IndexType, Writer

    from quad_record.bag import BagWriterOptions
    from quad_record.msgdefs import definition_or_empty
    opts = BagWriterOptions()
    pl = {k: bytearray(v) for k, v in payloads().items()}
    mix = _mix(n_msgs)
    comp = CompressionType.ZSTD if compression == 'zstd' else CompressionType.NONE
    c0, t0 = time.process_time(), time.perf_counter()
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=opts.chunk_size_bytes, compression=comp, index_types=IndexType.ALL,
                   repeat_channels=True, repeat_schemas=True, use_chunking=True,
                   use_statistics=True, use_summary_offsets=True, enable_crcs=True)
        w.start(profile='ros2', library='bench')
        ch = {}
        for topic, typ, _, _ in TOPICS:
            d = definition_or_empty(typ)
            sid = w.register_schema(name=typ, encoding=d.encoding, data=d.text.encode())
            ch[topic] = w.register_channel(topic=topic, message_encoding='cdr', schema_id=sid)
        for topic, k in mix:
            b = pl[topic]
            t = 10 * NS + k * TICK_NS
            _stamp(b, t)
            w.add_message(channel_id=ch[topic], log_time=t, data=bytes(b), publish_time=t,
                          sequence=0)
        w.finish()
    t3, p3 = time.perf_counter(), time.process_time()
    return {'messages': n_msgs, 'total_s': t3 - t0, 'cpu_s': p3 - c0,
            'msgs_per_s': n_msgs / (t3 - t0), 'cpu_us_per_msg': (p3 - c0) / n_msgs * 1e6,
            'bytes': path.stat().st_size}


# ===========================================================================
# publisher child
# ===========================================================================

def publisher_main(spec: dict) -> int:
    """Publish the mix: rate 'max' (as fast as possible) or 'full' (stack rates) for
    spec['seconds'] once the recorder is subscribed to every topic; prints one JSON line
    with the counts per topic and the publishing window (time.time_ns, system clock)."""
    import importlib

    import rclpy
    from rclpy.duration import Duration

    from quad_ros import qos
    rclpy.init()
    node = rclpy.create_node('bench_publisher', start_parameter_services=False)
    pl = {k: bytearray(v) for k, v in payloads().items()}
    pubs = {}
    for topic, typ, q, _ in TOPICS:
        pkg, _, cls = typ.split('/')
        msg = getattr(importlib.import_module(f'{pkg}.msg'), cls)
        pubs[topic] = node.create_publisher(msg, topic, getattr(qos, q))
    end = time.monotonic() + 60.0
    while not all(p.get_subscription_count() >= 1 for p in pubs.values()):
        if time.monotonic() > end:
            print(json.dumps({'error': 'recorder never subscribed'}), flush=True)
            return 1
        time.sleep(0.02)
    time.sleep(0.5)       # let the recorder's side of the discovery finish too
    print('GO', flush=True)
    counts = {t: 0 for t in pubs}
    seconds, full = spec['seconds'], spec['rate'] == 'full'
    order = [(t, every) for t, _, _, every in TOPICS]
    t_start = time.time_ns()
    m0 = time.monotonic()
    deadline = m0 + seconds
    k = 0
    while True:
        now = time.monotonic()
        if now >= deadline:
            break
        if full:
            due = m0 + k * 1e-3
            if due > now:
                time.sleep(due - now)
        t = 10 * NS + k * TICK_NS
        for topic, every in order:
            if k % every == 0:
                b = pl[topic]
                _stamp(b, t)
                pubs[topic].publish(bytes(b))
                counts[topic] += 1
        k += 1
    t_end = time.time_ns()
    acked = all(p.wait_for_all_acked(Duration(seconds=10)) for p in pubs.values())
    print(json.dumps({'counts': counts, 't_start_ns': t_start, 't_end_ns': t_end,
                      'ticks': k, 'acked': acked}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def listener_main(spec: dict) -> int:
    """The middleware's ceiling for the recorder: raw subscriptions of the same topics
    with the recorder's QoS (reliable, keep-last 1000; /clock too), a callback that
    only counts, spun the recorder's way (quad_ros.common.spin_node: EventsExecutor
    through spin_once). Prints one JSON line with the counts when stopped (SIGINT)."""
    import importlib

    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from quad_ros import common
    stop = common.StopRequest()
    stop.install()
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('recorder', start_parameter_services=False)
    counts = {}
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=spec.get('depth', 1000),
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    subs = []
    for topic, typ, _, _ in TOPICS:
        pkg, _, cls = typ.split('/')
        msg = getattr(importlib.import_module(f'{pkg}.msg'), cls)
        counts[topic] = 0

        def cb(_data, topic=topic):
            counts[topic] += 1
        subs.append(node.create_subscription(msg, topic, cb, qos, raw=True))
    try:
        common.spin_node(node, None, stop)
    finally:
        print(json.dumps({'counts': counts}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ===========================================================================
# ROS runs
# ===========================================================================

def _cpu(pid) -> int:
    a = thread_cpu_ns(pid)
    return a[0] + a[1]


def run_ros(rate: str, seconds: float, work: Path, log_dir: Path, instrument: bool = False,
            listener: bool = False) -> dict:
    """One recorder run (see the module docstring). instrument: the recorder runs under
    bench_ros_loop's thread-CPU instrumentation, snapshots at the first publish and when
    idle. listener: the no-op raw subscriber (listener_main) instead of the recorder;
    its counts replace the file's."""
    domain, mon = open_monitor()
    mon.close()                # only needed to pick a free domain
    env = ros_env(domain)
    out = work / f'rec_{rate}_{domain}.mcap'
    topics = '[' + ', '.join(f"'{t[0]}'" for t in TOPICS) + ']'
    args = ['--ros-args', '-p', f'output:={out}', '-p', 'overwrite:=true',
            '-p', 'use_sim_time:=true', '-p', f'topics:={topics}', '-p', 'discovery_period_s:=0.1']
    instr_file = log_dir / f'instr_recorder_{domain}.jsonl'
    if listener:
        cmd = [sys.executable, str(Path(__file__).resolve()), '--listener', json.dumps({})]
        rec = Child('listener', cmd, env, log_dir, stdout_pipe=True)
    elif instrument:
        cmd = [sys.executable, str(Path(__file__).resolve().parent / 'bench_ros_loop.py'),
               '--instrument', json.dumps({'role': 'recorder', 'argv': args})]
        rec = Child('recorder', cmd, dict(env, BENCH_INSTR_OUT=str(instr_file)), log_dir)
    else:
        rec = Child('recorder', [str(VENV_BIN / 'recorder')] + args, env, log_dir)
    pub = None
    try:
        me = [sys.executable, str(Path(__file__).resolve()), '--publisher',
              json.dumps({'rate': rate, 'seconds': seconds})]
        pub = Child('publisher', me, env, log_dir, stdout_pipe=True)
        samples = []             # (time.time_ns, recorder cpu ns), to read it at any instant
        line = None
        end = time.monotonic() + seconds + 90.0
        while line is None and time.monotonic() < end:
            samples.append((time.time_ns(), _cpu(rec.pid)))
            try:
                line = pub.lines.get(timeout=0.05)
            except queue.Empty:
                line = None
            if line == 'GO':
                if instrument:
                    os.kill(rec.pid, signal.SIGUSR1)
                line = None
            if not rec.alive():
                raise RuntimeError(f'recorder exited:\n{rec.tail()}')
        if line is None:
            raise RuntimeError(f'publisher gave no result:\n{pub.tail()}')
        r = json.loads(line)
        if 'error' in r:
            raise RuntimeError(r['error'])
        # Wait until the recorder is idle: < 2 ms CPU in each of 3 consecutive 50 ms polls.
        quiet, t_idle = 0, None
        while quiet < 3 and time.monotonic() < end:
            a = _cpu(rec.pid)
            t = time.time_ns()
            time.sleep(0.05)
            if _cpu(rec.pid) - a < 2_000_000:
                quiet += 1
                t_idle = t_idle or t
            else:
                quiet, t_idle = 0, None
            samples.append((time.time_ns(), _cpu(rec.pid)))
        if instrument:
            os.kill(rec.pid, signal.SIGUSR1)
            time.sleep(0.2)

        def cpu_at(t):
            return min(samples, key=lambda s: abs(s[0] - t))[1]
        cpu_ns = cpu_at(t_idle) - cpu_at(r['t_start_ns'])
        rec.stop(30.0)
        pub.stop()
        if listener:
            got = None
            while True:
                try:
                    ln = rec.lines.get(timeout=5.0)
                except queue.Empty:
                    break
                if ln is None:
                    break
                if ln.startswith('{'):
                    got = json.loads(ln)
            if got is None:
                raise RuntimeError(f'listener gave no counts:\n{rec.tail()}')
            counts, gaps = got['counts'], {}
        else:
            counts = _count(out)
            gaps = _gaps(out, r['ticks'])
        n_pub = sum(r['counts'].values())
        n_rec = sum(counts.get(t, 0) for t in r['counts'])
        window_s = (t_idle - r['t_start_ns']) * 1e-9
        pub_s = (r['t_end_ns'] - r['t_start_ns']) * 1e-9
        res = {'rate': rate, 'domain': domain, 'published': r['counts'], 'recorded': counts,
               'lost': {t: r['counts'][t] - counts.get(t, 0) for t in r['counts']},
               'messages_published': n_pub, 'messages_recorded': n_rec,
               'publish_s': pub_s, 'publish_msgs_per_s': n_pub / pub_s, 'window_s': window_s,
               'msgs_per_s': n_rec / window_s, 'recorder_cpu_s': cpu_ns * 1e-9,
               'cpu_us_per_msg': cpu_ns / max(1, n_rec) / 1e3,
               'recorder_cpu_load': cpu_ns * 1e-9 / window_s, 'acked': r['acked'],
               'drain_s': (t_idle - r['t_end_ns']) * 1e-9,
               'bytes': out.stat().st_size if out.exists() else 0,
               'loadavg_1min': os.getloadavg()[0], 'missing_runs': gaps}
        if instrument:
            # per message instead of per cycle
            res['instrument'] = _instrument_result({'recorder': instr_file}, max(1, n_rec))
        return res
    finally:
        for c in (pub, rec):
            if c is not None:
                c.stop()
        if out.exists():
            out.unlink()


def _gaps(path: Path, ticks: int) -> dict:
    """Runs of missing stamps per topic: {topic: [[first missing tick, length], ...]} (at
    most 10 per topic), to see where a loss happened (start, end, a stall)."""
    from mcap.reader import make_reader
    seen = {t[0]: set() for t in TOPICS}
    with open(path, 'rb') as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            sec, nsec = struct.unpack_from('<iI', m.data, 4)
            seen[ch.topic].add((sec * NS + nsec - 10 * NS) // TICK_NS)
    out = {}
    for topic, _, _, every in TOPICS:
        runs, start = [], None
        for k in range(0, ticks, every):
            if k not in seen[topic]:
                start = k if start is None else start
            elif start is not None:
                runs.append([start, (k - start) // every])
                start = None
        if start is not None:
            runs.append([start, (ticks - start) // every])
        if runs:
            out[topic] = runs[:10]
    return out


def _count(path: Path) -> dict:
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        summ = make_reader(f).get_summary()
    ch = {cid: c.topic for cid, c in summ.channels.items()}
    return {ch[cid]: n for cid, n in summ.statistics.channel_message_counts.items()}


# ===========================================================================
# main / report
# ===========================================================================

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--seconds', type=float, default=3.0, help='publishing time per ROS run')
    ap.add_argument('--raw-messages', type=int, default=60000)
    ap.add_argument('--publisher', help=argparse.SUPPRESS)
    ap.add_argument('--listener', help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.publisher:
        return publisher_main(json.loads(a.publisher))
    if a.listener:
        return listener_main(json.loads(a.listener))
    info = machine_info(extra_packages=('mcap', 'rclpy'))
    t0 = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    log_dir = work / 'logs'
    log_dir.mkdir()
    cases = [('raw BagWriter zstd', lambda: raw_bagwriter(work / 'bw.mcap', a.raw_messages, 'zstd')),
             ('raw BagWriter none', lambda: raw_bagwriter(work / 'bwn.mcap', a.raw_messages, 'none')),
             ('raw mcap Writer zstd', lambda: raw_mcap(work / 'mc.mcap', a.raw_messages, 'zstd')),
             ('ROS saturated', lambda: run_ros('max', a.seconds, work, log_dir)),
             ('ROS ceiling: no-op raw subscriber, saturated',
              lambda: run_ros('max', a.seconds, work, log_dir, listener=True)),
             ('ROS full rate', lambda: run_ros('full', a.seconds, work, log_dir))]
    runs = {k: [] for k, _ in cases}
    try:
        for r in range(a.repeats):
            for name, fn in (cases if r % 2 == 0 else cases[::-1]):
                res = fn()
                runs[name].append(res)
                print(f'[{r + 1}/{a.repeats}] {name}: {res["msgs_per_s"]:.0f} msg/s, '
                      f'{res["cpu_us_per_msg"]:.1f} us CPU/msg', file=sys.stderr)
        instr = run_ros('max', a.seconds, work, log_dir, instrument=True)
    except BaseException:
        print(f'logs kept in {log_dir}', file=sys.stderr)
        raise
    total = time.monotonic() - t0
    report(runs, instr, a, info, total)
    for p in work.glob('*.mcap'):
        p.unlink()
    for p in log_dir.glob('*'):
        p.unlink()
    log_dir.rmdir()
    work.rmdir()
    return 0


def _depths() -> str:
    """The keep-last depths in force (quad_ros.qos and the recorder's qos_depth default)."""
    from quad_record import recorder_node
    from quad_ros import qos
    rec = next((p.default for p in getattr(recorder_node, 'PARAMETERS', ())
                if p.name == 'qos_depth'), '?')
    return (f'publishers: state {qos.STATE_QOS.depth}, commands {qos.COMMAND_QOS.depth}, /clock '
            f'{qos.CLOCK_PUB_QOS.depth}; recorder subscriptions {rec}')


def report(runs, instr, a, info, total):
    pl = payloads()
    res = {'machine': info, 'repeats': a.repeats, 'seconds': a.seconds,
           'payload_bytes': {k: len(v) for k, v in pl.items()}, 'full_rate_msgs_per_s':
           FULL_RATE_MSGS_PER_S, 'runs': runs, 'total_wall_s': total}
    raw = summarize([r['msgs_per_s'] for r in runs['raw BagWriter zstd']])
    raw_cpu = summarize([r['cpu_us_per_msg'] for r in runs['raw BagWriter zstd']])
    rows = []
    for name, rs in runs.items():
        rate = summarize([r['msgs_per_s'] for r in rs])
        cpu = summarize([r['cpu_us_per_msg'] for r in rs])
        extra = ''
        if name.startswith('ROS') and 'ceiling' not in name:
            lost = sum(sum(r['lost'].values()) for r in rs)
            pubd = sum(r['messages_published'] for r in rs)
            extra = (f'published {statistics.median(r["publish_msgs_per_s"] for r in rs):.0f} msg/s; '
                     f'lost {lost} of {pubd} ({100 * lost / max(1, pubd):.2g} %); recorder CPU '
                     f'load {statistics.median(r["recorder_cpu_load"] for r in rs):.2f} cores')
        x_raw = '' if name == 'ROS full rate' else f'{rate["median"] / raw["median"]:.2f}'
        rows.append([name, fmt_stats(rate, '{:.0f}'), x_raw, fmt_stats(cpu, '{:.1f}'),
                     f'{cpu["median"] / raw_cpu["median"]:.2f}', f'{1e6 / cpu["median"]:.0f}',
                     extra])
    sat = runs['ROS saturated']
    ratio = statistics.median(r['msgs_per_s'] for r in sat) / raw['median']
    full = runs['ROS full rate']
    zero = all(all(v == 0 for v in r['lost'].values()) for r in full)
    res['ratio_saturated_over_raw'] = ratio
    res['zero_loss_full_rate'] = zero
    loads = [r['loadavg_1min'] for r in sat + full]
    body = section_header('Recorder throughput through ROS vs the raw writers (issue 8, benchmark 4)',
                          info)
    body += ('Payloads (CDR bytes): ' + ', '.join(f'{k} {len(v)}' for k, v in pl.items()) +
             f'; the stack\'s mix (per 1 ms: odom_ned, odom, imu, /clock; motor_speeds every 2 ms; '
             f'{FULL_RATE_MSGS_PER_S:.0f} msg/s at full rate). {a.repeats} repeats, interleaved. '
             f'Raw writers: {a.raw_messages} messages into a file (process time of this process). '
             f'ROS: `recorder` (use_sim_time, zstd, explicit topics) in its own process, a '
             f'publisher process with the simulator\'s QoS publishing serialized bytes for '
             f'{a.seconds:g} s; rate = messages in the file / (first publish .. recorder idle), CPU = '
             f'the recorder process (all threads). 1-minute load average during the ROS runs '
             f'{min(loads):.1f}-{max(loads):.1f} on {info["cpu_count"]} cores. Whole script '
             f'{total:.0f} s.\n\n')
    body += md_table(['case', 'msgs/s (min / med / max)', 'x raw BagWriter zstd',
                      'CPU us/msg (min / med / max)', 'CPU x raw', 'msgs per CPU-second (median)',
                      'notes'], rows) + '\n\n'
    goal = 'met' if ratio >= 0.5 else 'NOT met'
    ceil = runs.get('ROS ceiling: no-op raw subscriber, saturated')
    if ceil:
        c_rate = statistics.median(r['msgs_per_s'] for r in ceil)
        res['ratio_ceiling_over_raw'] = c_rate / raw['median']
        res['ratio_saturated_over_ceiling'] = ratio * raw['median'] / c_rate
        body += (f'- The middleware\'s ceiling: a subscriber that only counts (raw, the '
                 f'recorder\'s QoS and executor) takes {c_rate:.0f} msg/s = '
                 f'{c_rate / raw["median"]:.2f} of the raw writer; the recorder reaches '
                 f'{ratio * raw["median"] / c_rate:.2f} of that ceiling. A goal above the '
                 f'ceiling cannot be met by any recorder on rclpy here.\n')
    cap = (1.0 / statistics.median(r['cpu_us_per_msg'] for r in sat)) / (1.0 / raw_cpu['median'])
    res['ratio_cpu_capacity'] = cap
    body += (f'- Goal (ROS >= half the raw writer\'s rate): saturated recorder / raw BagWriter zstd = '
             f'{ratio:.2f}: {goal}. Per CPU-second (what a dedicated core would give, middleware '
             f'threads included): {cap:.2f} of the raw writer.\n')
    per_topic = '; '.join(f'{t} {r["published"][t]} / {r["recorded"].get(t, 0)}'
                          for r in full[:1] for t in r['published'])
    n_ok = sum(all(v == 0 for v in r['lost'].values()) for r in full)
    body += (f'- Zero loss at the stack\'s full rates: {n_ok} of {len(full)} repeats '
             f'(first repeat, published / in the file: {per_topic}).\n')
    for i, r in enumerate(full):
        if r['missing_runs']:
            runs_s = '; '.join(f'{t}: ' + ', '.join(f'{n} from tick {k}' for k, n in v[:3])
                               for t, v in r['missing_runs'].items())
            body += (f'  - repeat {i + 1} (load {r["loadavg_1min"]:.1f}): missing runs {runs_s} '
                     f'(a stall of the recorder longer than the queues hold: {_depths()}).\n')
    body += ('- Saturated: the publisher outruns the recorder; the loss column is what the '
             f'keep-last queues ({_depths()}) dropped.\n')
    res['instrumented'] = instr
    ins = instr.get('instrument', {}).get('recorder')
    if ins:
        f = ins['functions']
        spin = next((v for k, v in f.items() if k.startswith('executor:')), None)
        parts = ', '.join(f'`{k}` {v["us_per_cycle"]:.1f}' for k, v in
                          sorted(f.items(), key=lambda kv: -kv[1]['us_per_cycle'])
                          if not k.startswith('executor:'))
        oth = instr['cpu_us_per_msg'] - ins['main_cpu_us']
        body += (f'- Where the recorder\'s CPU goes (one instrumented saturated run, '
                 f'{instr["messages_recorded"]} messages, {instr["cpu_us_per_msg"]:.1f} us CPU per '
                 f'message in all): main thread {ins["main_cpu_us"]:.1f} us per message, of it the '
                 f'executor\'s spin_once {spin["us_per_cycle"] if spin else float("nan"):.1f} '
                 f'({spin["calls_per_cycle"] if spin else float("nan"):.2f} calls per message), '
                 f'inside it: {parts}; the middleware threads {oth:.1f} us per message.\n')
    write_json('recorder', res)
    update_section('recorder', body)
    print('wrote bench/results/recorder.json and the recorder section', file=sys.stderr)


if __name__ == '__main__':
    sys.exit(main())
