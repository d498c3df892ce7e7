"""Micro-benchmark of the raw CDR fast path (quad_ros.cdr) against the typed path, per
message, in one process (a script, not a test).

Per hot message of the lockstep graph, the two halves of its trip as the nodes do them:
* build + publish: the typed path fills the message (quad_ros.conversions, reusing the
  message object where the node does) and publishes it (rclpy serializes it); the raw
  path encodes the bytes (quad_ros.cdr) and publishes them (publish_raw);
* take + decode: rclpy's take of one message from the subscription (what an executor
  does: deserialised into a Python message, or the bytes of a raw subscription) and the
  node's decoding (conversions / cdr).
Times are CPU time of this thread per message (time.thread_time, so other load on the
machine counts little), the minimum over REPEATS batches of BATCH messages. One
publisher and one subscription per message type in this process on a private domain
(localhost): Fast DDS delivers between them as between two processes on the host.

    .venv/bin/python bench/bench_cdr.py [--repeats N] [--batch N] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def _free_domain() -> int:
    """A ROS domain no other run on this host uses (bench_ros_loop's choice)."""
    from bench.bench_ros_loop import open_monitor
    domain, mon = open_monitor()
    mon.close()
    return domain


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--batch', type=int, default=200)
    ap.add_argument('--json', default=None)
    a = ap.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    import rclpy
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import Imu, JointState
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from quad_core.frames import ned_frd_to_enu_flu_unchecked, quat_to_xyzw
    from quad_core.types import MotorCommand, VehicleState
    from quad_core.vehicle import load_vehicle
    from quad_planner.flatness import flat_to_setpoints
    from quad_planner.trajectories import Circle
    from quad_ros import cdr
    from quad_ros import conversions as conv
    from quad_ros.qos import STATE_QOS

    vehicle = load_vehicle('crazyflie')
    circle = Circle(center_ned_m=(0.0, 0.0, -1.0), radius_m=1.0, omega_radps=1.0)
    sps = flat_to_setpoints([circle.sample(3.0 + i * 0.002) for i in range(251)], vehicle)
    offs = [i * 2_000_000 for i in range(251)]
    q = np.array([0.96, 0.05, -0.1, 0.25])
    flat = [0.3, -0.2, -1.0, 0.5, 0.1, -0.05, *(q / np.linalg.norm(q)).tolist(),
            0.01, -0.2, 0.3, 1800.0, 1810.0, 1790.0, 1805.0]
    om, sf = np.array(flat[10:13]), np.array([0.1, -0.2, -9.7])
    w = np.array(flat[13:17])

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=_free_domain(),
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_cdr', context=ctx, enable_rosout=False,
                             start_parameter_services=False)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    # typed messages reused as the nodes reuse them
    m_ned, m_enu = Odometry(), Odometry()
    m_enu.header.frame_id, m_enu.child_frame_id = 'map', 'base_link'
    m_imu = conv.imu_message(0, (0, 0, 0), (0, 0, 0), '', 0.0, 0.0)
    m_clock = ClockMsg()
    enc_ned, enc_enu, enc_imu = cdr.OdometryNedEncoder(), cdr.OdometryEnuEncoder(), cdr.ImuEncoder('', 0.0, 0.0)

    def typed_odom_ned(t):
        f = flat
        st = VehicleState(np.array(f[0:3]), np.array(f[3:6]), np.array(f[6:10]),
                          np.array(f[10:13]), np.array(f[13:17]))
        return conv.state_to_odometry_ned(st, t, '', out=m_ned)

    def typed_odom_enu(t):                   # dynamics_node._fill_odom_enu
        f = flat
        o = ned_frd_to_enu_flu_unchecked(f[0:3], f[6:10], f[3:6], f[10:13])
        conv.ns_to_time(t, m_enu.header.stamp)
        pose, tw = m_enu.pose.pose, m_enu.twist.twist
        pose.position.x, pose.position.y, pose.position.z = o.p_enu_m
        qq = pose.orientation
        qq.x, qq.y, qq.z, qq.w = quat_to_xyzw(o.q_enu_flu)
        tw.linear.x, tw.linear.y, tw.linear.z = o.v_flu_mps
        tw.angular.x, tw.angular.y, tw.angular.z = o.omega_flu_radps
        return m_enu

    def raw_odom_enu(t):
        f = flat
        o = ned_frd_to_enu_flu_unchecked(f[0:3], f[6:10], f[3:6], f[10:13])
        return enc_enu(t, o.p_enu_m, o.q_enu_flu, o.v_flu_mps, o.omega_flu_radps)

    cmd = MotorCommand(w)
    cases = [
        # name, type, typed build, raw build
        ('odom_ned (sim)', Odometry, typed_odom_ned,
         lambda t: enc_ned(t, flat[0:3], flat[6:10], flat[3:6], flat[10:13])),
        ('odom ENU (sim)', Odometry, typed_odom_enu, raw_odom_enu),
        ('imu (sim)', Imu, lambda t: conv.imu_message(t, om, sf, '', out=m_imu),
         lambda t: enc_imu(t, om, sf)),
        ('/clock (sim)', ClockMsg, lambda t: conv.clock_message(t, out=m_clock), cdr.clock_bytes),
        ('motor_speeds (controller)', JointState,
         lambda t: conv.motor_command_to_joint_state(cmd, t),
         lambda t: cdr.motor_speeds_bytes(t, cmd.rotor_speeds_radps)),
        ('setpoint, 251 points (planner)', MultiDOFJointTrajectory,
         lambda t: conv.setpoints_to_trajectory(sps, t, offs),
         lambda t: cdr.setpoints_to_trajectory_bytes(sps, t, offs)),
    ]
    decoders = {
        'odom_ned (sim)': [
            ('controller', lambda m: (conv.odometry_stamp_ns(m), conv.odometry_ned_to_state(m)),
             lambda b: cdr.decode_odometry_ned(b)),
            ('planner', lambda m: (conv.odometry_stamp_ns(m), conv.odometry_ned_to_state(m)),
             lambda b: cdr.decode_odometry_ned(b, state=False))],
        'motor_speeds (controller)': [
            ('sim', lambda m: (conv.motor_speeds_from_joint_state(m), conv.odometry_stamp_ns(m)),
             cdr.decode_motor_speeds)],
        'setpoint, 251 points (planner)': [
            ('controller', lambda m: conv.trajectory_to_setpoints(m, vehicle),
             lambda b: cdr.decode_trajectory(b, vehicle))],
        'odom ENU (sim)': [('user', conv.odometry_enu_to_state, cdr.decode_odometry_enu)],
        'imu (sim)': [('user', conv.imu_to_frd, cdr.decode_imu)],
    }

    results = []
    cpu = time.thread_time
    try:
        for k, (name, typ, build_typed, build_raw) in enumerate(cases):
            topic = f'bench_{k}'
            pub = node.create_publisher(typ, topic, STATE_QOS)
            sub_t = node.create_subscription(typ, topic, lambda m: None, STATE_QOS)
            sub_r = node.create_subscription(typ, topic, lambda m: None, STATE_QOS, raw=True)
            for _ in range(200):
                if pub.get_subscription_count() >= 2:
                    break
                ex.spin_once(0.02)
            batch = a.batch if 'setpoint' not in name else max(10, a.batch // 20)
            row = {'message': name, 'bytes': len(build_raw(1))}

            def drain():
                for sub in (sub_t, sub_r):
                    while sub.handle.take_message(sub.msg_type, sub.raw) is not None:
                        pass
            best = {}
            paths = (('typed', build_typed), ('raw', build_raw))
            for rep in range(a.repeats):     # interleaved, order alternating
                for path, build in (paths if rep % 2 else paths[::-1]):
                    drain()
                    t0 = cpu()
                    for i in range(batch):
                        pub.publish(build(1_000_000 + i))
                    t1 = cpu()
                    for i in range(batch):
                        build(1_000_000 + i)
                    t2 = cpu()
                    drain()
                    m = build(1_000_000)
                    t3 = cpu()
                    for i in range(batch):
                        pub.publish(m)
                    t4 = cpu()
                    for key, v in (('publish', t1 - t0), ('build_only', t2 - t1),
                                   ('publish_only', t4 - t3)):
                        k = f'{path}_{key}_us'
                        best[k] = min(best.get(k, float('inf')), v / batch * 1e6)
            row.update(best)
            drain()
            # take + decode: fill both subscriptions' queues, take one by one
            for dec_name, dec_typed, dec_raw in decoders.get(name, [(None, None, None)]):
                for path, sub, dec in (('typed', sub_t, dec_typed), ('raw', sub_r, dec_raw)):
                    best_take = best_all = float('inf')
                    for _ in range(a.repeats):
                        while sub.handle.take_message(sub.msg_type, sub.raw) is not None:
                            pass
                        data = build_raw(5)
                        for i in range(batch):
                            pub.publish(data)
                        time.sleep(0.05 + batch * 0.0005)
                        t0 = cpu()
                        got = []
                        while len(got) < batch:
                            m = sub.handle.take_message(sub.msg_type, sub.raw)
                            if m is None:
                                break
                            got.append(m[0])
                        t1 = cpu()
                        if dec is not None:
                            for m in got:
                                dec(m)
                        t2 = cpu()
                        if got:
                            best_take = min(best_take, (t1 - t0) / len(got))
                            best_all = min(best_all, (t2 - t0) / len(got))
                    row[f'{path}_take_us'] = best_take * 1e6
                    if dec is not None:
                        d = row.setdefault('decode', {}).setdefault(dec_name, {})
                        d[f'{path}_take_decode_us'] = best_all * 1e6
            node.destroy_publisher(pub)
            node.destroy_subscription(sub_t)
            node.destroy_subscription(sub_r)
            results.append(row)
    finally:
        node.destroy_node()
        ctx.try_shutdown()

    print('CPU us per message (min over repeats); build = conversions / cdr only, publish = '
          'rclpy publish of a built message')
    print(f'{"message":32s} {"":6s} | {"build":^15s} | {"publish":^15s} |')
    print(f'{"":32s} {"bytes":>6s} | {"typed":>7s} {"raw":>7s} | {"typed":>7s} {"raw":>7s} |')
    for r in results:
        print(f'{r["message"]:32s} {r["bytes"]:6d} | {r["typed_build_only_us"]:7.1f} '
              f'{r["raw_build_only_us"]:7.1f} | {r["typed_publish_only_us"]:7.1f} '
              f'{r["raw_publish_only_us"]:7.1f} |')
    print()
    print(f'{"message":32s} {"bytes":>6s} | build+publish us: {"typed":>8s} {"raw":>8s} {"x":>6s}'
          f' | take+decode us: {"by":>10s} {"typed":>8s} {"raw":>8s} {"x":>6s}')
    for r in results:
        tp, rp = r['typed_publish_us'], r['raw_publish_us']
        decs = r.get('decode') or {'(take only)': {'typed_take_decode_us': r['typed_take_us'],
                                                    'raw_take_decode_us': r['raw_take_us']}}
        first = True
        for by, d in decs.items():
            td, rd = d['typed_take_decode_us'], d['raw_take_decode_us']
            lead = (f'{r["message"]:32s} {r["bytes"]:6d} | {"":18s}{tp:8.1f} {rp:8.1f} {tp / rp:6.1f}'
                    if first else f'{"":32s} {"":6s} | {"":18s}{"":8s} {"":8s} {"":6s}')
            print(f'{lead} | {"":16s}{by:>10s} {td:8.1f} {rd:8.1f} {td / rd:6.1f}')
            first = False
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
