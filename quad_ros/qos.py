"""QoS profiles of quad_flight's topics, chosen on purpose (use these, not a bare depth).

* STATE_QOS (odom_ned, odom, imu, gps): RELIABLE, KEEP_LAST 1000, VOLATILE.
  Lockstep needs every state delivered (a lost odom_ned stalls the handshake until
  the simulator re-sends it); the deep queue absorbs a slow subscriber such as the
  recorder without blocking the simulator (keep-last never blocks the writer).
  A best-effort subscriber (e.g. rviz's default sensor QoS) still matches a
  reliable publisher. 1000 (2 s at 500 Hz): 100 was seen to drop 30 states when a
  recorder stalled under load.
* COMMAND_QOS (motor_speeds): RELIABLE, KEEP_LAST STATE_DEPTH, VOLATILE. One command
  per state, so the sim itself needs few in flight; the depth is for the recorder,
  which must not lose commands when it stalls (depth 10 lost 89 in a row in a soak).
* SETPOINT_QOS (setpoint horizons): RELIABLE, KEEP_LAST 10, VOLATILE. Horizons are
  superseded by newer ones; old ones are not worth replaying to a late joiner.
* PLAN_QOS (planned_path and other latched data): RELIABLE, TRANSIENT_LOCAL,
  KEEP_LAST 1: a late subscriber gets the current plan. Subscribers must ask for
  TRANSIENT_LOCAL too to receive it.
* CLOCK_PUB_QOS (/clock publisher): RELIABLE, KEEP_LAST STATE_DEPTH, VOLATILE. rclpy's own
  TimeSource subscribes to /clock with BEST_EFFORT depth 1
  (rclpy/time_source.py: QoSProfile(depth=1, reliability=BEST_EFFORT)), as does
  rclcpp's ClockQoS; a RELIABLE writer matches both BEST_EFFORT and RELIABLE readers
  (e.g. a recorder asking for reliable), whereas a BEST_EFFORT writer would not
  match the latter. The writer keeps STATE_DEPTH samples so a reliable recorder that
  stalls still gets every /clock (rclpy's TimeSource only wants the newest one and
  asks for depth 1 on its side).
* CLOCK_SUB_QOS: what TimeSource uses, for nodes subscribing /clock themselves.
* PROGRESS_QOS (recorder progress reports, quad_ros.recorder_gate): RELIABLE,
  KEEP_LAST 10, VOLATILE: only the newest report of each recorder matters.
* PARAMETERS_QOS (each node's parameter record, quad_ros.param_record): RELIABLE,
  TRANSIENT_LOCAL, KEEP_LAST 100: a recorder that starts late still gets the start-up
  record and the latest 100 run-time changes of every node.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['STATE_QOS', 'COMMAND_QOS', 'SETPOINT_QOS', 'PLAN_QOS', 'CLOCK_PUB_QOS',
           'CLOCK_SUB_QOS', 'PROGRESS_QOS', 'PARAMETERS_QOS', 'STATE_DEPTH']

STATE_DEPTH = 1000

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STATE_DEPTH,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STATE_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
SETPOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STATE_DEPTH,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
CLOCK_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.BEST_EFFORT,
                           durability=DurabilityPolicy.VOLATILE)
PROGRESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
PARAMETERS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
