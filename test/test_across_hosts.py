"""The graph works across hosts (issue 7): the simulator in one network namespace, the
planner and the controller in another, joined only by a veth pair, fly a lockstep
figure-8 that is tracked as well as on one host.

Two "hosts" on this machine: network namespaces ``qf<pid>a`` (dynamics_node) and
``qf<pid>b`` (planner_node, controller_node, an observer), each with ``lo`` up and one
end of a veth pair (10.X.Y.1/24 and 10.X.Y.2/24, X and Y random per run). The veth is
created inside the namespaces and they are joined only to each other: no interface of
the host takes part and no packet leaves the machine. A multicast route (224.0.0.0/4 on
the veth) is added in each namespace for SPDP discovery (Fast DDS sends to 239.255.0.1;
Fast DDS 2.14 was measured to discover without it too, since it picks the sending
interface itself, but an RMW going through the routing table needs it).

Discovery opt-in: every quad_flight process defaults to
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (quad_ros.common.default_localhost_discovery),
whose automatic discovery does not reach another namespace. The processes here are therefore started, through
``ip netns exec <ns>`` with the WHOLE environment of the test, with the explicit opt-in
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (ROS_STATIC_PEERS removed) and a ROS_DOMAIN_ID of
their own. The ``static_peers`` case uses the other way a user can ask: the range left
at LOCALHOST and ROS_STATIC_PEERS=<the other namespace's address> (REP 2009: static
peers are contacted whatever the automatic range).

Control: a second observer in namespace B stays at the LOCALHOST default (no static
peers) on the same domain. It must see the local planner and controller (so it is alive
and on the domain). In the SUBNET case it must see neither the simulator nor a single
state from namespace A: the default keeps a process off other hosts' multicast
discovery, and the flight depends on the opt-in. In the static-peers case it IS reached
(measured, rmw_fastrtps Jazzy: LOCALHOST turns multicast off and looks for peers on
127.0.0.1 only, but still listens for unicast discovery on every interface), so the
default is not a firewall: a host naming this one in ROS_STATIC_PEERS reaches its
LOCALHOST processes; the test pins that, as the README states it.

Start order: observers and planner in B, the simulator in A (it holds the state at t=0
until a controller appears), the controller in B once the observer has discovered the
simulator's odom_ned, so that the observer receives the whole flight.

Checks: every lockstep state from t=0 to the simulator's stop time (``max_sim_time_s`` =
4 s, 2001 states) received across the link, every 2 ms, none missing, and no failsafe
(the lockstep never broke); every state has the planner's setpoint; figure-8 tracking
RMS < 4.6 mm and max < 9.2 mm (the controller issue's bound, as in test_integration.py)
with the vehicle really moving; the veth byte counters account for at least two copies
of every state A -> B and one command per state B -> A (the data went through the
link, not a same-host shared-memory shortcut); SIGINT ends every process with status 0.
The simulator's ``failsafe_timeout_s`` is raised to 30 s for this (FAILSAFE_TIMEOUT_S
says why). Teardown (kill what is left, by pid, then ``ip netns del``) runs in the
fixture's finalizer, so also when a check fails; the test also checks it worked.

Skipped, with the reason, where ``ip netns add`` fails (not root, no CAP_SYS_ADMIN, no
iproute2). Runtime of the two cases together: 24-65 s on the shared 2-core machine
(load 8-15 from other work; the lockstep ran at 70-460 steps/s across the link).

The observer runs as ``python test_across_hosts.py --observe NAME`` (see :func:`observe`):
a node printing JSON lines (wall times are its time.monotonic()).
"""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

NS = 1_000_000_000
DT_NS = 2_000_000                  # control period of the scenarios (500 Hz)
T_END_S = 4.0                      # dynamics_node max_sim_time_s: it stops stepping here
FIGURE8_RMS_BOUND_M = 0.0046       # controller issue bound (test_integration.py)
WAIT_S = 90.0                      # wall-time limit of one wait (loaded 2-core machine)
# The simulator's wait for a command before it steps on alone. Its default (0.5 s) is
# tuned for one host, where the state and the command go through shared memory. Across
# UDP a datagram can be lost (receive-buffer drops were counted in the loaded namespace
# B, tens per run), and DDS reliability resends it only once a heartbeat reveals the
# gap, at worst the writer's periodic one (Fast DDS: every 3 s); the lockstep then waits
# for it. Measured on the shared 2-core machine (load 8-15): the longest wall gap
# between two states 0.2-0.65 s in most runs, 2.8 s with 42 drops, once over 5 s; with
# 0.5 s and then 5 s the lockstep broke into the failsafe (vehicle falls, test fails)
# in 3 runs of ~14. The wait only delays noticing a dead controller, which this test
# notices itself (every wait fails when a process exits), so it is long here.
FAILSAFE_TIMEOUT_S = 30.0
IP_TIMEOUT_S = 20.0


# ---------------------------------------------------------------------------
# the observer (a subprocess inside a namespace)
# ---------------------------------------------------------------------------

def observe(name: str = 'observer') -> int:
    """Observer node ``name``: prints one JSON line per event on stdout until SIGINT.

    * ``{"ev": "node", "name": n, "w": wall}`` a node name seen in the graph for the
      first time (checked at 10 Hz of wall time);
    * ``{"ev": "odom_publishers", "n": count, "w": wall}`` the number of /odom_ned
      publishers in the graph changed;
    * ``{"ev": "odom", "t": stamp_ns, "p": p_ned_m [3], "w": wall}`` every odom_ned;
    * ``{"ev": "ref", "t": t_ns, "p": p_ned_ref_m [3]}`` every setpoint time of the
      received horizons, once (header.stamp + time_from_start, transforms[0]);
    * ``{"ev": "ref_conflict", "t": t_ns}`` overlapping horizons disagreeing.
    Reads the setpoint fields directly (not through quad_ros.conversions), so it is
    an independent reading of the planner's output."""
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from quad_ros.common import run_node
    from quad_ros.qos import SETPOINT_QOS, STATE_QOS

    out = sys.stdout

    def emit(**kw):
        out.write(json.dumps(kw, separators=(',', ':')) + '\n')

    class Observer(Node):
        def __init__(self):
            super().__init__(name, enable_rosout=False)
            self.names: set = set()
            self.n_pub = 0
            self.ref: dict = {}
            self.create_subscription(Odometry, '/odom_ned', self.on_odom, STATE_QOS)
            self.create_subscription(MultiDOFJointTrajectory, '/setpoint', self.on_setpoint,
                                     SETPOINT_QOS)
            self.create_timer(0.1, self.on_graph)

        def on_graph(self):
            for node_name, _ in self.get_node_names_and_namespaces():
                if node_name not in self.names:
                    self.names.add(node_name)
                    emit(ev='node', name=node_name, w=time.monotonic())
            n = self.count_publishers('/odom_ned')
            if n != self.n_pub:
                self.n_pub = n
                emit(ev='odom_publishers', n=n, w=time.monotonic())

        def on_odom(self, m):
            s, p = m.header.stamp, m.pose.pose.position
            emit(ev='odom', t=s.sec * NS + s.nanosec, p=[p.x, p.y, p.z], w=time.monotonic())

        def on_setpoint(self, m):
            t0 = m.header.stamp.sec * NS + m.header.stamp.nanosec
            for pt in m.points:
                t = t0 + pt.time_from_start.sec * NS + pt.time_from_start.nanosec
                tr = pt.transforms[0].translation
                p = [tr.x, tr.y, tr.z]
                if t not in self.ref:
                    self.ref[t] = p
                    emit(ev='ref', t=t, p=p)
                elif self.ref[t] != p:
                    emit(ev='ref_conflict', t=t)

    def done(_node) -> int:
        out.flush()
        return 0
    return run_node(Observer, [name], on_exit=done)


class ObserverLog:
    """The observer's JSON lines, read incrementally from its log file (stderr goes
    there too: non-JSON lines, e.g. rcl warnings, are kept apart in ``other``)."""

    def __init__(self, path: Path):
        self.path = path
        self._pos = 0
        self._partial = b''
        self.nodes: dict[str, float] = {}        # name -> wall time first seen
        self.odom: list[tuple[int, list, float]] = []
        self.ref: dict[int, list] = {}
        self.conflicts: list[int] = []
        self.odom_publishers = 0
        self.other: list[str] = []

    def update(self) -> 'ObserverLog':
        with open(self.path, 'rb') as f:
            f.seek(self._pos)
            data = f.read()
        self._pos += len(data)
        lines = (self._partial + data).split(b'\n')
        self._partial = lines.pop()
        for raw in lines:
            try:
                e = json.loads(raw)
            except ValueError:
                self.other.append(raw.decode(errors='replace'))
                continue
            ev = e.get('ev') if isinstance(e, dict) else None
            if ev == 'node':
                self.nodes.setdefault(e['name'], e['w'])
            elif ev == 'odom':
                self.odom.append((e['t'], e['p'], e['w']))
            elif ev == 'ref':
                self.ref[e['t']] = e['p']
            elif ev == 'odom_publishers':
                self.odom_publishers = e['n']
            elif ev == 'ref_conflict':
                self.conflicts.append(e['t'])
            else:
                self.other.append(raw.decode(errors='replace'))
        return self

    def latest_ns(self) -> int:
        return self.odom[-1][0] if self.odom else -1


# ---------------------------------------------------------------------------
# network namespaces
# ---------------------------------------------------------------------------

def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(['ip', *args], stdin=subprocess.DEVNULL, capture_output=True,
                       text=True, timeout=IP_TIMEOUT_S)
    if check and r.returncode != 0:
        raise AssertionError(f'ip {" ".join(args)} failed ({r.returncode}): {r.stderr.strip()}')
    return r


@dataclass
class NetnsPair:
    """Two network namespaces joined by a veth pair; ``dev[ns]`` is the veth end in
    ``ns`` (named like the namespace), ``addr[ns]`` its IPv4 address."""
    names: tuple[str, str]
    addr: dict = field(default_factory=dict)
    dev: dict = field(default_factory=dict)
    procs: list = field(default_factory=list)
    created: list = field(default_factory=list)

    @property
    def a(self) -> str:
        return self.names[0]

    @property
    def b(self) -> str:
        return self.names[1]

    def exec_argv(self, ns: str, argv: list) -> list:
        # iproute2 execs the command in place (no fork without -all): the pid Popen
        # returns is the node's own, so signals reach it directly
        return ['ip', 'netns', 'exec', ns, *argv]

    def start(self, name: str, ns: str, argv: list, env: dict, log_dir: Path):
        from helpers_ros import Proc
        p = Proc(name, self.exec_argv(ns, argv), env, log_dir)
        self.procs.append(p)
        return p

    def veth_stats(self, ns: str) -> dict:
        """Counters of the veth end in ``ns``: {'tx': {'bytes', 'dropped', ...}, 'rx': ...}."""
        s = json.loads(ip('-n', ns, '-s', '-j', 'link', 'show', self.dev[ns]).stdout)[0]
        return s.get('stats64', s.get('stats'))

    def veth_bytes(self, ns: str) -> tuple[int, int]:
        """(tx, rx) byte counters of the veth end in ``ns``."""
        st = self.veth_stats(ns)
        return int(st['tx']['bytes']), int(st['rx']['bytes'])

    def links(self, ns: str) -> set:
        return {link['ifname'] for link in json.loads(ip('-n', ns, '-j', 'link', 'show').stdout)}

    def udp_counters(self, ns: str) -> dict:
        """UDP counters of ``ns`` (its /proc/net/snmp: InDatagrams, RcvbufErrors, ...)."""
        r = subprocess.run(self.exec_argv(ns, ['cat', '/proc/net/snmp']), capture_output=True,
                           text=True, check=True, timeout=IP_TIMEOUT_S)
        rows = [line.split()[1:] for line in r.stdout.splitlines() if line.startswith('Udp:')]
        return dict(zip(rows[0], map(int, rows[1])))

    def pids(self, ns: str) -> list[int]:
        r = ip('netns', 'pids', ns, check=False)
        return [int(x) for x in r.stdout.split()] if r.returncode == 0 else []

    def teardown(self) -> list[str]:
        """Kill the processes still running (ours, by pid), delete the namespaces (the
        veth goes with them). Idempotent; returns what had to be forced."""
        forced = []
        for p in self.procs:
            if p.alive():
                forced.append(f'{p.name} (pid {p.pid}) killed')
                p.kill9()
        for ns in list(self.created):
            # anything else still inside was started by this test (a namespace is ours)
            for pid in self.pids(ns):
                forced.append(f'pid {pid} in {ns} killed')
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            r = ip('netns', 'del', ns, check=False)
            if r.returncode != 0:
                forced.append(f'ip netns del {ns}: {r.stderr.strip()}')
            self.created.remove(ns)
        return forced


def netns_list() -> set:
    r = ip('netns', 'list', check=False)
    return {line.split()[0] for line in r.stdout.splitlines() if line.strip()}


@pytest.fixture
def netns_pair():
    """qf<pid>a <-veth-> qf<pid>b, 10.X.Y.1/24 and .2/24; skipped if namespaces cannot be
    made. Torn down in the finalizer whatever happened."""
    if shutil.which('ip') is None:
        pytest.skip('iproute2 (`ip`) not installed: cannot make network namespaces')
    tag = f'qf{os.getpid()}'
    pair = NetnsPair((tag + 'a', tag + 'b'))
    try:
        for ns in pair.names:
            r = ip('netns', 'add', ns, check=False)
            if r.returncode != 0:
                pytest.skip(f'cannot create a network namespace (`ip netns add {ns}`: '
                            f'{r.stderr.strip()}); needs root or CAP_SYS_ADMIN')
            pair.created.append(ns)
        rng = random.Random()             # a fresh private /24 every run
        net = f'10.{rng.randrange(256)}.{rng.randrange(256)}'
        pair.dev = {pair.a: pair.a, pair.b: pair.b}
        # both ends born inside the namespaces: the pair never touches the host's ones
        r = ip('link', 'add', pair.a, 'netns', pair.a, 'type', 'veth',
               'peer', 'name', pair.b, 'netns', pair.b, check=False)
        if r.returncode != 0:
            pytest.skip(f'cannot create a veth pair: {r.stderr.strip()}')
        for i, ns in enumerate(pair.names, start=1):
            pair.addr[ns] = f'{net}.{i}'
            ip('-n', ns, 'addr', 'add', f'{net}.{i}/24', 'dev', pair.dev[ns])
            ip('-n', ns, 'link', 'set', 'lo', 'up')
            ip('-n', ns, 'link', 'set', pair.dev[ns], 'multicast', 'on', 'up')
            ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', pair.dev[ns])
        yield pair
    finally:
        pair.teardown()


# ---------------------------------------------------------------------------
# the flight
# ---------------------------------------------------------------------------

def discovery_env(domain_id: int, case: str, peer_addr: str) -> dict:
    """The test's whole environment with this case's discovery settings."""
    from helpers_ros import make_env
    env = make_env(domain_id)
    env.pop('ROS_STATIC_PEERS', None)
    env.pop('ROS_LOCALHOST_ONLY', None)       # deprecated; would override the range
    if case == 'subnet':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
    elif case == 'static_peers':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env['ROS_STATIC_PEERS'] = peer_addr
    else:
        raise ValueError(f'unknown discovery case {case!r}')
    return env


def message_sizes_bytes() -> tuple[int, int]:
    """Serialized sizes [bytes] of one odom_ned (frame ids as the simulator sets them)
    and a lower bound of one motor_speeds command (4 rotor names and speeds)."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    o = Odometry()
    o.header.frame_id, o.child_frame_id = 'map_ned', 'base_link_frd'
    j = JointState(name=[f'rotor_{i}' for i in range(4)], velocity=[0.0] * 4)
    return len(serialize_message(o)), len(serialize_message(j))


@pytest.mark.parametrize('case', ['subnet', 'static_peers'])
def test_lockstep_figure8_across_two_network_namespaces(netns_pair, tmp_path, case):
    from conftest import next_domain_id
    from helpers_ros import environ_of, node_argv, wait_for
    pair = netns_pair
    a, b = pair.a, pair.b
    domain = next_domain_id()
    env_a = discovery_env(domain, case, pair.addr[b])
    env_b = discovery_env(domain, case, pair.addr[a])
    # the control observer: the project default, no static peers
    env_lo = discovery_env(domain, 'subnet', '')
    env_lo['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    observer = [sys.executable, str(Path(__file__).resolve()), '--observe']

    # isolation: each namespace holds lo and its veth end only (no host interface)
    for ns in (a, b):
        assert pair.links(ns) == {'lo', pair.dev[ns]}, ip('-n', ns, 'link').stdout
    host_links = {link['ifname'] for link in json.loads(ip('-j', 'link', 'show').stdout)}
    assert not host_links & set(pair.dev.values())

    # Start order: observers and planner (B), the simulator (A: it holds the state at
    # t=0, re-sending it, until a controller appears), then once the observer has
    # discovered the simulator's odom_ned the controller (B), so that the observer gets
    # the whole flight from t=0 (the lockstep does not wait for observers).
    obs = pair.start('observer', b, observer + ['observer'], env_b, tmp_path)
    lo_obs = pair.start('observer_localhost', b, observer + ['observer_localhost'], env_lo,
                        tmp_path)
    planner = pair.start('planner', b, node_argv('planner_node', 'figure8'), env_b, tmp_path)
    log, lo_log = ObserverLog(obs.log), ObserverLog(lo_obs.log)
    wait_for(lambda: 'planner' in log.update().nodes, WAIT_S,
             'the planner in the graph of namespace B', [obs, lo_obs, planner])
    tx_a0, rx_a0 = pair.veth_bytes(a)
    udp0 = {ns: pair.udp_counters(ns) for ns in (a, b)}
    t_sim = time.monotonic()
    sim = pair.start('sim', a, node_argv('dynamics_node', 'figure8',
                                         {'max_sim_time_s': T_END_S,
                                          'failsafe_timeout_s': FAILSAFE_TIMEOUT_S}),
                     env_a, tmp_path)
    wait_for(lambda: log.update().odom_publishers > 0, WAIT_S,
             'the simulator\'s odom_ned discovered from namespace B', [obs, lo_obs, planner, sim])
    t_discovered = time.monotonic()
    controller = pair.start('controller', b, node_argv('controller_node', 'figure8'), env_b,
                            tmp_path)
    procs = [obs, lo_obs, planner, controller, sim]
    t_end_ns = int(round(T_END_S * NS))
    wait_for(lambda: log.update().latest_ns() >= t_end_ns, WAIT_S,
             f'odom_ned across the link up to sim time {T_END_S} s', procs)
    udp1 = {ns: pair.udp_counters(ns) for ns in (a, b)}
    lost = {ns: {k: udp1[ns][k] - udp0[ns][k] for k in ('RcvbufErrors', 'SndbufErrors',
                                                        'InErrors')} for ns in (a, b)}
    for ns in (a, b):
        st = pair.veth_stats(ns)
        lost[ns]['veth_dropped'] = st['tx']['dropped'] + st['rx']['dropped']
    wait_for(lambda: {'planner', 'controller'} <= set(lo_log.update().nodes), WAIT_S,
             'planner and controller in the localhost observer\'s graph', procs)
    tx_a1, rx_a1 = pair.veth_bytes(a)

    # the opt-in reached the processes (their exec'd environment)
    for p in procs:
        e = environ_of(p.pid)
        want = 'LOCALHOST' if p is lo_obs or case == 'static_peers' else 'SUBNET'
        assert (e.get('ROS_AUTOMATIC_DISCOVERY_RANGE'), e.get('ROS_DOMAIN_ID')) == \
            (want, str(domain)), p.name
    codes = {p.name: p.stop() for p in (sim, planner, controller, obs, lo_obs)}
    log.update()
    lo_log.update()
    assert codes == dict.fromkeys(codes, 0), {p.name: p.tail() for p in procs
                                              if codes[p.name] != 0}

    # lockstep across the link: every state from t=0 to the stop time, none missing (the
    # observer was matched before the lockstep started; re-sent states count once)
    run = np.array(sorted({t for t, _, _ in log.odom}))
    want = np.arange(0, t_end_ns + DT_NS, DT_NS)
    if not np.array_equal(run, want):
        lost_t = sorted(set(want.tolist()) - set(run.tolist()))
        extra = sorted(set(run.tolist()) - set(want.tolist()))
        pytest.fail(f'odom_ned stamps are not every 2 ms from 0 to {T_END_S} s: '
                    f'{len(lost_t)} missing (first {lost_t[:3]}), {len(extra)} unexpected '
                    f'(first {extra[:3]})')

    # tracking: every state of the run has its setpoint; figure-8 RMS within the bound
    assert not log.conflicts, f'overlapping horizons disagree at {log.conflicts[:3]}'
    missing = [t for t in run if t not in log.ref]
    assert not missing, f'{len(missing)} states without a setpoint, first {missing[0]} ns'
    odom = {}
    for t, p, _ in log.odom:
        assert odom.setdefault(t, p) == p, f'two different states stamped {t} ns'
    p_odom = np.array([odom[t] for t in run])
    p_ref = np.array([log.ref[t] for t in run])
    e = np.linalg.norm(p_odom - p_ref, axis=1)
    rms = float(np.sqrt(np.mean(e ** 2)))
    span = np.ptp(p_ref, axis=0)
    # lockstep pace: from the first step (t = 2 ms received) to the stop time
    w_step = {}
    for t, _, w in log.odom:
        w_step.setdefault(t, w)
    steps_per_s = (len(run) - 2) / max(w_step[run[-1]] - w_step[run[1]], 1e-9)
    w_run = sorted(w for t, _, w in log.odom if t >= run[1])
    stall = max(np.diff(w_run)) if len(w_run) > 1 else 0.0
    print(f'\n[{case}] {a}/{b} {pair.addr[a]}<->{pair.addr[b]} domain {domain}: '
          f'{len(run)} states {run[0] / NS:.3f}..{run[-1] / NS:.3f} s, every 2 ms; '
          f'lockstep {steps_per_s:.0f} steps/s wall; figure-8 RMS {rms * 1e3:.3f} mm, '
          f'max {e.max() * 1e3:.3f} mm; ref span N {span[0]:.2f} m E {span[1]:.2f} m; '
          f'veth A tx {(tx_a1 - tx_a0) / 1e6:.2f} MB rx {(rx_a1 - rx_a0) / 1e6:.2f} MB; '
          f'sim start -> its odom_ned discovered in B {t_discovered - t_sim:.2f} s; '
          f'longest wall gap between '
          f'states {stall:.3f} s; UDP and veth drops {lost}')
    assert 'failsafe' not in sim.text(), 'the lockstep broke (sim failsafe):\n' + sim.tail()
    assert span[0] > 0.5 and span[1] > 0.2, 'the vehicle must have flown the figure-8'
    assert rms < FIGURE8_RMS_BOUND_M
    assert e.max() < 2 * FIGURE8_RMS_BOUND_M

    # the states and commands went through the veth (not a same-host shortcut): the
    # observer and the controller each got every state, one command answered each
    odom_b, cmd_b = message_sizes_bytes()
    assert tx_a1 - tx_a0 >= 2 * len(run) * odom_b, (tx_a1 - tx_a0, len(run), odom_b)
    assert rx_a1 - rx_a0 >= (len(run) - 1) * cmd_b, (rx_a1 - rx_a0, len(run), cmd_b)

    # control: the LOCALHOST observer in namespace B (it saw its neighbours: waited for)
    reached = sorted(set(lo_log.nodes) - {'observer', 'observer_localhost', 'planner',
                                          'controller'}), len(lo_log.odom)
    if case == 'subnet':
        # SUBNET peers announce by multicast, which a LOCALHOST participant does not
        # listen to: nothing from namespace A reaches it
        assert reached == ([], 0), reached
    else:
        # rmw_fastrtps (Jazzy) LOCALHOST drops multicast and looks for peers on 127.0.0.1
        # only, but still listens for unicast discovery on every interface: the
        # simulator, naming namespace B's address in ROS_STATIC_PEERS, reaches it too.
        # Not a firewall (README, discovery paragraph): if this starts failing, an RMW
        # update restricted LOCALHOST to loopback, and that paragraph must change.
        assert reached[0] == ['dynamics_node'] and reached[1] > 0, reached

    # teardown leaves nothing (the finalizer runs it again, a no-op, on the normal path)
    forced = pair.teardown()
    assert not forced, forced
    assert not netns_list() & {a, b}


if __name__ == '__main__':
    if len(sys.argv) == 3 and sys.argv[1] == '--observe':
        sys.exit(observe(sys.argv[2]))
    sys.exit(f'usage: {sys.argv[0]} --observe NODE_NAME')
