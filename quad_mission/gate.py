"""The start gate and the run's monitor node: wait until every node of the run is in the
graph and subscribed (stack_ready), then unpause the simulator through its
set_parameters service (open_gate); the monitor follows /clock and sends the goal.
"""
from __future__ import annotations

import math
import sys
import time

from quad_mission.plan import NodeSpec, sim_topics
from quad_mission.scenarios import CLI_NODE, PROG

__all__ = ['Monitor', 'stack_ready', 'set_parameters', 'unpause_values', 'open_gate',
           'MONITOR_CLOCK_TOPICS', 'STARTUP_TIMEOUT_S', 'GRAPH_SETTLE_S']

MONITOR_CLOCK_TOPICS = ('/clock',)      # what this command's Monitor follows


#: Wall-time limits [s].
STARTUP_TIMEOUT_S = 60.0     # until the graph is complete; then until the first /clock tick


GRAPH_SETTLE_S = 0.2         # the graph complete this long before the simulator is unpaused


class Monitor:
    """This command's own small node: sim time of the clock topic(s), the gate (unpausing
    the simulator, :meth:`set_parameters`) and the goal of the 'goal' scenario."""

    def __init__(self, clock_topics=MONITOR_CLOCK_TOPICS):
        import rclpy
        from rosgraph_msgs.msg import Clock

        from quad_ros.node_base import QuadNode
        from quad_ros.qos import CLOCK_SUB_QOS
        self.node = QuadNode(CLI_NODE, start_parameter_services=False)
        self.latest_ns = {t: None for t in clock_topics}
        for t in clock_topics:
            self.node.create_subscription(Clock, t, self._cb(t), CLOCK_SUB_QOS)
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._goal_pubs = {}

    def _cb(self, topic):
        def on_clock(msg):
            self.latest_ns[topic] = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        return on_clock

    def spin_once(self, timeout_s: float):
        self.executor.spin_once(timeout_sec=timeout_s)

    @property
    def min_ns(self) -> int | None:
        vals = list(self.latest_ns.values())
        return None if any(v is None for v in vals) else min(vals)

    def set_parameters(self, node_fqn: str, values: dict, timeout_s: float,
                       abort=lambda: False) -> str | None:
        """Set parameters of the node ``node_fqn`` (see :func:`set_parameters`)."""
        return set_parameters(self.node, self.spin_once, node_fqn, values, timeout_s, abort)

    def goal_publisher(self, namespace: str):
        """The (cached) goal_pose publisher of a vehicle; create it early, so it is matched
        with the planner's subscription before the goal is due (volatile QoS: a goal sent
        before the match would be lost)."""
        from geometry_msgs.msg import PoseStamped
        topic = f'{namespace}/goal_pose'
        pub = self._goal_pubs.get(topic)
        if pub is None:
            pub = self._goal_pubs[topic] = self.node.create_publisher(PoseStamped, topic, 10)
        return pub

    def send_goal(self, namespace: str, p_enu_m, yaw_enu_rad: float, frame_prefix: str) -> bool:
        """Publish a goal in '<prefix>map' (ENU) if a subscriber is matched; False if not."""
        from geometry_msgs.msg import PoseStamped
        pub = self.goal_publisher(namespace)
        if pub.get_subscription_count() == 0:
            return False
        msg = PoseStamped()
        msg.header.frame_id = f'{frame_prefix}map'
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(x) for x in p_enu_m)
        msg.pose.orientation.z = math.sin(0.5 * yaw_enu_rad)
        msg.pose.orientation.w = math.cos(0.5 * yaw_enu_rad)
        pub.publish(msg)
        return True

    def close(self):
        try:
            self.executor.shutdown(timeout_sec=0.5)
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass
        self.node.destroy_node()


def stack_ready(node, specs: list[NodeSpec]) -> bool:
    """True when the graph (as ``node`` sees it) shows every node of ``specs``, each
    controller subscribed to its setpoint and odom_ned topics and publishing motor_speeds,
    each planner subscribed to odom_ned and, when recording, the recorder subscribed to
    each vehicle's setpoint, motor_speeds and planned_path and to everything the
    simulator publishes: then the simulator can be unpaused, and nobody misses its
    first state (t=0)."""
    have = {f'{ns.rstrip("/")}/{n}' for n, ns in node.get_node_names_and_namespaces()}
    if not {s.fqn for s in specs} <= have:
        return False

    def subs(topic):
        return {i.node_name for i in node.get_subscriptions_info_by_topic(topic)}

    def pubs(topic):
        return {i.node_name for i in node.get_publishers_info_by_topic(topic)}
    rec = any(s.role == 'recorder' for s in specs)
    for ns in sorted({s.namespace for s in specs if s.role == 'controller'}):
        ns = ns.rstrip('/')
        if not ('controller' in subs(f'{ns}/setpoint') and 'controller' in subs(f'{ns}/odom_ned')
                and 'controller' in pubs(f'{ns}/motor_speeds')
                and 'planner' in subs(f'{ns}/odom_ned')):
            return False
        if rec and not all('recorder' in subs(f'{ns}/{t}')
                           for t in ('setpoint', 'motor_speeds', 'planned_path')):
            return False
    if rec and not all('recorder' in subs(t) for t, *_ in sim_topics(specs)):
        return False
    return True


def set_parameters(node, spin_once, node_fqn: str, values: dict, timeout_s: float,
                   abort=lambda: False) -> str | None:
    """Set parameters of the node ``node_fqn`` through its set_parameters service, from
    ``node`` (spun by ``spin_once(timeout_s)``), waiting up to timeout_s of wall time for
    it. The values are applied in the order given. None when done, else why not."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli = node.create_client(SetParameters, f'{node_fqn}/set_parameters')
    end = time.monotonic() + timeout_s

    def wait(done, late: str) -> str | None:
        """Spin until done() (None), abort() ('aborted') or the deadline (late)."""
        while not done():
            if abort():
                return 'aborted'
            if time.monotonic() > end:
                return f'{node_fqn}/set_parameters {late} {timeout_s:.0f} s'
            spin_once(0.05)
        return None
    try:
        why = wait(cli.service_is_ready, 'not available after')
        if why:
            return why
        fut = cli.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        why = wait(fut.done, 'did not answer within')
        if why:
            return why
        bad = [r.reason for r in fut.result().results if not r.successful]
        return f'{node_fqn} refused {sorted(values)}: {bad[0]}' if bad else None
    finally:
        node.destroy_client(cli)


def unpause_values(node, topics) -> dict:
    """The simulator's unpause request: ``start_subscribers`` = the subscription counts
    ``node`` sees on ``topics`` (the simulator's), then ``paused`` = false."""
    expected = [f'{t}={n}' for t in topics if (n := node.count_subscribers(t)) > 0]
    # start_subscribers first: rclpy applies the parameters of one request in order
    return ({'start_subscribers': expected} if expected else {}) | {'paused': False}


def open_gate(monitor: Monitor, specs: list[NodeSpec], abort=lambda: False) -> str | None:
    """The start gate: wait (up to STARTUP_TIMEOUT_S) until :func:`stack_ready` has held for
    GRAPH_SETTLE_S, then unpause the simulator (set_parameters paused=false), so every node
    (the recorder above all) gets everything from its first state at t=0.

    This process seeing the recorder's subscriptions does not prove the simulator sees
    them: each pair of processes discovers each other on its own, and a lost first reply
    is only repeated at the next announcement, seconds later (measured: with the
    simulator unpaused at once, 25-50 % of runs recorded no /clock). So the unpause also
    sets the simulator's ``start_subscribers`` to the subscription counts this process
    sees on the simulator's topics, and the simulator holds its first state until its own
    graph shows and has matched them. After STARTUP_TIMEOUT_S with an incomplete graph the
    simulation starts anyway (warning). Returns None, or why the simulator could not be
    unpaused ('aborted' on abort())."""
    sim = next(s for s in specs if s.role == 'sim')
    end = time.monotonic() + STARTUP_TIMEOUT_S
    since = None
    while True:
        if abort():
            return 'aborted'
        monitor.spin_once(0.05)
        now = time.monotonic()
        if stack_ready(monitor.node, specs):
            since = now if since is None else since
            if now - since >= GRAPH_SETTLE_S:
                break
        else:
            since = None
        if now > end:
            print(f'{PROG}: warning: the node graph is still incomplete after '
                  f'{STARTUP_TIMEOUT_S:.0f} s; starting the simulation anyway', file=sys.stderr)
            break
    values = unpause_values(monitor.node, [t for t, *_ in sim_topics(specs)])
    return monitor.set_parameters(sim.fqn, values, STARTUP_TIMEOUT_S, abort)
