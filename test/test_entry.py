"""quad_ros.entry: a Ctrl-C while a node is still importing (numpy, numba, rclpy) is a
quiet exit 0, as Ctrl-C to a running node is (issue 9; it used to be a
KeyboardInterrupt traceback and a death by SIGINT, status -2).

Deterministic: the test waits until the process catches SIGTERM (/proc/<pid>/status
SigCgt; Python itself catches only SIGINT, so SIGTERM caught means the early stop is
installed) and sends SIGINT at once, while the node module is still being imported
(hundreds of milliseconds later it would be spinning)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
NODES = ['dynamics_node', 'planner_node', 'controller_node', 'recorder']


def _catches(pid: int, sig: int) -> bool:
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('SigCgt:'):
                    return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    except OSError:
        pass
    return False


def _imported(pid: int, module_file: str) -> bool:
    try:
        with open(f'/proc/{pid}/maps') as f:
            return module_file in f.read()
    except OSError:
        return False


@pytest.mark.parametrize('exe', NODES)
def test_sigint_during_imports_is_a_quiet_exit(exe, ros_env, tmp_path):
    args = [str(BIN / exe)]
    if exe == 'recorder':
        args += ['--ros-args', '-p', f'output:={tmp_path / "r.mcap"}']
    p = subprocess.Popen(args, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        deadline = time.monotonic() + 30.0
        while not _catches(p.pid, signal.SIGTERM):
            assert p.poll() is None and time.monotonic() < deadline, 'no early stop handler'
            time.sleep(0.002)
        # rclpy's C extension is not mapped yet: the signal lands inside the imports
        during_imports = not _imported(p.pid, '_rclpy_pybind11')
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, (p.returncode, err[-2000:])
    assert 'Traceback' not in err and 'KeyboardInterrupt' not in err, err[-2000:]
    print(f'\n{exe}: SIGINT {"during" if during_imports else "after"} the imports: '
          f'exit {p.returncode}')
    assert during_imports, 'the signal came after the imports: the test did not test them'


# A node whose teardown hangs (destroy_node never returns), run through run_node.
_HANGING = """
import sys, time
from rclpy.node import Node
from quad_ros import common
class Hanging(Node):
    def __init__(self):
        super().__init__('hanging')
        self.create_timer(0.05, lambda: None)
        print('spinning', flush=True)
    def destroy_node(self):
        time.sleep(300)
sys.exit(common.run_node(Hanging, sys.argv, prog='hanging'))
"""


def test_a_hung_teardown_ends_with_the_stacks_and_the_nodes_status(ros_env):
    """quad_ros.common.TeardownGuard: a teardown step that does not return within
    TEARDOWN_TIMEOUT_S (wall time) ends the process with the node's own status (0 after
    SIGINT), a dump of every thread's stack and one warning line naming the step."""
    from quad_ros.common import TEARDOWN_TIMEOUT_S
    p = subprocess.Popen([sys.executable, '-c', _HANGING], env=ros_env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert p.stdout.readline().strip() == 'spinning', p.stderr.read()
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, (p.returncode, err[-2000:])
    lines = [ln for ln in err.splitlines() if ln.startswith('hanging: ')]
    assert lines == [f'hanging: warning: destroy_node() did not return within '
                     f'{TEARDOWN_TIMEOUT_S:g} s (ROS teardown hung; stacks above); exiting '
                     'with status 0'], err[-2000:]
    assert 'in destroy_node' in err, 'the stacks name the hung call'
    # defined in wall time: never before the limit (on a loaded machine, maybe later)
    assert took >= TEARDOWN_TIMEOUT_S, took
    print(f'\nhung teardown ended {took:.2f} s after SIGINT (limit {TEARDOWN_TIMEOUT_S} s)')


# A reliable subscriber that counts what it receives and prints the count at SIGINT.
_COUNTING = """
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
rclpy.init()
node = Node('counting')
got = []
node.create_subscription(UInt32, '/flush_t', lambda m: got.append(m.data),
                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
print('ready', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
print(len(got), len(set(got)), flush=True)
"""

# A node run through run_node that publishes a reliable UInt32 every 2 ms once it has
# a subscriber (500 at once, first), and prints how many it published after its teardown's flush.
_PUBLISHING = """
import sys
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
from quad_ros import common
class Publishing(Node):
    def __init__(self):
        super().__init__('publishing')
        self.pub = self.create_publisher(
            UInt32, '/flush_t', QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.n = 0
        self.create_timer(0.002, self.tick)
    def tick(self):
        if self.n == 0 and self.pub.get_subscription_count() == 0:
            return
        for _ in range(500 if self.n == 0 else 1):   # a burst first, then every 2 ms
            self.pub.publish(UInt32(data=self.n))
            self.n += 1
        if self.n == 500:
            print('matched', flush=True)
    def destroy_node(self):
        print('published', self.n, flush=True)
        super().destroy_node()
sys.exit(common.run_node(Publishing, sys.argv, prog='publishing'))
"""


def _start(script, env):
    return subprocess.Popen([sys.executable, '-c', script], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _readline_or_fail(p, want, timeout_s=60.0):
    """The first stdout line of p, which must be ``want`` (read with a deadline)."""
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    assert sel.select(timeout_s), f'no {want!r} within {timeout_s} s'
    line = p.stdout.readline().strip()
    assert line == want, (line, p.stderr.read() if p.poll() is not None else '')


@pytest.mark.parametrize('subscriber', ['running', 'stopped'])
def test_a_stopping_node_waits_for_its_reliable_subscribers(subscriber, ros_env):
    """quad_ros.common.flush_publishers, in run_node's teardown: a node stopped with
    SIGINT first waits (at most FLUSH_TIMEOUT_S) until its reliable subscribers have
    acknowledged everything it published, so a subscriber that is alive gets every
    message; one that does not acknowledge (here: SIGSTOPped) costs one warning line
    naming the topic, and the exit status stays 0."""
    from quad_ros.common import FLUSH_TIMEOUT_S
    sub = _start(_COUNTING, ros_env)
    pub = None
    try:
        _readline_or_fail(sub, 'ready')
        pub = _start(_PUBLISHING, ros_env)
        _readline_or_fail(pub, 'matched')
        if subscriber == 'stopped':
            os.kill(sub.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        pub.send_signal(signal.SIGINT)
        out, err = pub.communicate(timeout=60)
        took = time.monotonic() - t0
        if subscriber == 'stopped':
            os.kill(sub.pid, signal.SIGCONT)
        sub.send_signal(signal.SIGINT)
        sub_out, sub_err = sub.communicate(timeout=60)
    finally:
        for p in (sub, pub):
            if p is not None and p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
                p.wait()
    assert pub.returncode == 0, (pub.returncode, err[-2000:])
    published = int(out.split()[-1])
    warned = [ln for ln in err.splitlines() if ln.startswith('publishing: warning: ')]
    print(f'\nsubscriber {subscriber}: published {published}, teardown {took:.2f} s, '
          f'subscriber got {sub_out.strip()!r}; warnings {warned}')
    if subscriber == 'running':
        assert warned == [], err[-2000:]
        assert len(sub_out.split()) == 2, (
            f'the subscriber printed {sub_out!r} (status {sub.returncode}):\n{sub_err[-3000:]}')
        got, distinct = map(int, sub_out.split())
        assert got == distinct == published, (got, distinct, published)
    else:
        assert len(warned) == 1 and '/flush_t' in warned[0], err[-2000:]
        assert f'within {FLUSH_TIMEOUT_S:g} s' in warned[0]
        assert took >= FLUSH_TIMEOUT_S, took      # it did wait, in wall time


def test_no_node_registers_qos_event_handlers(tmp_path):
    """Every quad_flight node is a QuadNode (quad_ros.node_base): its publishers and
    subscriptions, rclpy's own /parameter_events publisher and the TimeSource's /clock
    subscription included, carry no QoS event handler, so the EventsExecutor never
    registers one (a lock-order inversion in rmw_fastrtps 8.4.3). A plain rclpy Node
    has them (the check can fail), and event callbacks a caller passes are kept."""
    import rclpy
    from rclpy.event_handler import EventHandler, SubscriptionEventCallbacks
    from rclpy.node import Node
    from std_msgs.msg import UInt32

    from conftest import next_domain_id
    from quad_control.node import ControllerNode
    from quad_planner.node import PlannerNode
    from quad_record.recorder_node import RecorderNode
    from quad_ros.node_base import QuadNode
    from quad_sim.node import DynamicsNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=next_domain_id(),
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    nodes = []

    def make(cls, *args, **params):
        ros_args = [a for k, v in params.items() for a in ('-p', f'{k}:={v}')]
        node = cls(*args, cli_args=['--ros-args', *ros_args], use_global_arguments=False,
                   context=ctx)
        nodes.append(node)
        return node

    def handlers(node):
        return [w for w in node.waitables if isinstance(w, EventHandler)]
    try:
        plain = make(Node, 'plain')
        plain.create_subscription(UInt32, 'x', lambda m: None, 10)
        assert handlers(plain), 'a plain rclpy Node has default QoS event handlers'
        ours = [make(DynamicsNode, use_sim_time='false'), make(ControllerNode, use_sim_time='true'),
                make(PlannerNode, use_sim_time='true'),
                make(RecorderNode, use_sim_time='true', output=str(tmp_path / 'r.mcap'))]
        for node in ours:
            assert list(node.publishers) and handlers(node) == [], node.get_name()
        assert len(list(ours[3].subscriptions)) > 3     # the recorder subscribed to the others'
        assert any(s.topic_name == '/clock' for s in ours[1].subscriptions)  # TimeSource's
        kept = make(QuadNode, 'kept')
        kept.create_subscription(UInt32, 'x', lambda m: None, 10,
                                 event_callbacks=SubscriptionEventCallbacks(
                                     incompatible_qos=lambda e: None,
                                     use_default_callbacks=False))
        assert len(handlers(kept)) == 1
    finally:
        for node in nodes:
            node.destroy_node()
        ctx.try_shutdown()
