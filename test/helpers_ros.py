"""Small shared helpers for the reliability tests (issue 9): node subprocesses, a probe
node in this process, waiting on conditions with timeouts, and /proc readings.

The one copy of the process wrapper (Proc), ``exe``, ``ros_value`` and ``node_argv``:
test_integration, test_planner_node and test_controller_node use them too.
(test_integration.py keeps its own Probe: raw payloads of every stack topic on an
EventsExecutor, deserialized lazily, for five 500 Hz streams.)

Rules kept here: every subprocess gets the WHOLE environment of the test (the ROS wheels
re-exec Python), its own ROS_DOMAIN_ID and localhost discovery; waits are on conditions
with a wall-time limit, never fixed sleeps; the probe never busy-polls (condition
variable, woken by every received message).
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import next_domain_id

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / 'quad_mission' / 'scenarios'
BIN = Path(sys.executable).parent
NS = 1_000_000_000
WAIT_S = 90.0          # generous wall-time limit of a single wait (loaded CI machine)

#: RejectionCounter log line (quad_ros.common.RejectionCounter.reject).
REJECT_LOG_RE = re.compile(r'^rejected (?P<what>\S+) \((?P<kind>\w+)\): .*'
                           r'\[(?P<n>\d+) (?P=kind) rejections? so far\]$', re.S)


# ---------------------------------------------------------------------------
# environment and executables
# ---------------------------------------------------------------------------

def make_env(domain_id: int | None = None, **extra) -> dict:
    """The whole environment of this process, a fresh ROS_DOMAIN_ID, localhost discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(next_domain_id() if domain_id is None else domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.update({k: str(v) for k, v in extra.items()})
    return env


def exe(name: str) -> list[str]:
    """argv prefix of a console script of this package (the venv's bin, else PATH)."""
    p = BIN / name
    if p.is_file():
        return [str(p)]
    found = shutil.which(name)
    assert found, f'console script {name} not installed (pip install -e .)'
    return [found]


def ros_value(v) -> str:
    """A parameter value as ``-p name:=<value>`` text (YAML: bools lower case, lists in
    brackets, numbers by repr; numpy scalars and arrays as their Python values)."""
    if hasattr(v, 'tolist'):            # numpy scalar or array: repr would say np.float64(..)
        v = v.tolist()
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(ros_value(x) for x in v) + ']'
    if isinstance(v, str):
        return v
    return repr(v)


def node_argv(executable: str, scenario: str | None = None, params: dict | None = None,
              namespace: str | None = None, params_file: str | Path | None = None) -> list[str]:
    """``<executable> --ros-args [-r __ns:=...] [--params-file <scenario>.yaml]
    [--params-file <params_file>] -p k:=v ...``"""
    a = exe(executable) + ['--ros-args']
    if namespace:
        a += ['-r', f'__ns:={namespace}']
    if scenario:
        a += ['--params-file', str(SCENARIOS / f'{scenario}.yaml')]
    if params_file is not None:
        a += ['--params-file', str(params_file)]
    for k, v in (params or {}).items():
        a += ['-p', f'{k}:={ros_value(v)}']
    return a


# ---------------------------------------------------------------------------
# processes
# ---------------------------------------------------------------------------

class Proc:
    """One node process in its own session; stdout+stderr to a log file (``text``,
    ``tail``, ``lines``, ``count``)."""

    def __init__(self, name: str, argv: list, env: dict, log_dir: Path, cwd=None):
        self.name = name
        self.argv = list(argv)
        self.log = Path(log_dir) / f'{name}.log'
        n = 1
        while self.log.exists():          # a restarted node keeps the old log
            n += 1
            self.log = Path(log_dir) / f'{name}.{n}.log'
        self._f = open(self.log, 'wb')
        self.started = time.monotonic()
        self.p = subprocess.Popen(self.argv, env=env, cwd=cwd, stdin=subprocess.DEVNULL,
                                  stdout=self._f, stderr=subprocess.STDOUT,
                                  start_new_session=True)

    @property
    def pid(self) -> int:
        return self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def text(self) -> str:
        return self.log.read_text(errors='replace')

    def tail(self, n: int = 2000) -> str:
        return self.text()[-n:]

    @property
    def lines(self) -> list[str]:
        """The output so far, line by line."""
        return self.text().splitlines()

    def count(self, pattern: str) -> int:
        """Lines of the output so far matching the regular expression ``pattern``."""
        r = re.compile(pattern)
        return sum(1 for x in self.lines if r.search(x))

    def stop(self, sig=signal.SIGINT, timeout_s: float = 20.0) -> int:
        """Send ``sig``, wait; returns the exit status (SIGKILL and test failure on a hang)."""
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
                self._f.close()
                pytest.fail(f'{self.name} did not exit within {timeout_s} s of {sig!r}:\n'
                            + self.tail())
        self._f.close()
        return self.p.returncode

    def kill9(self) -> None:
        self.p.send_signal(signal.SIGKILL)
        self.p.wait(10)
        self._f.close()

    def rss_kb(self) -> int:
        return rss_kb(self.pid)

    def cpu_s(self) -> float:
        return cpu_s(self.pid)


def rss_kb(pid: int) -> int:
    """VmRSS of a process [kB] (/proc/<pid>/status)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    raise AssertionError(f'no VmRSS for pid {pid}')


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s] (/proc/<pid>/stat)."""
    f = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf('SC_CLK_TCK')


def environ_of(pid: int) -> dict:
    """The environment a process was exec'd with (/proc/<pid>/environ)."""
    raw = Path(f'/proc/{pid}/environ').read_bytes()
    out = {}
    for item in raw.split(b'\0'):
        if b'=' in item:
            k, v = item.split(b'=', 1)
            out[k.decode(errors='replace')] = v.decode(errors='replace')
    return out


def udp_ports(pid: int) -> set[tuple[str, int]]:
    """(local address, port) of every UDP socket the process holds (/proc/<pid>/fd socket
    inodes matched against /proc/<pid>/net/udp)."""
    inodes = set()
    fd_dir = Path(f'/proc/{pid}/fd')
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        m = re.fullmatch(r'socket:\[(\d+)\]', target)
        if m:
            inodes.add(m.group(1))
    out = set()
    for line in Path(f'/proc/{pid}/net/udp').read_text().splitlines()[1:]:
        parts = line.split()
        if len(parts) > 9 and parts[9] in inodes:
            hexip, hexport = parts[1].split(':')
            ip = '.'.join(str(b) for b in reversed(bytes.fromhex(hexip)))
            out.add((ip, int(hexport, 16)))
    return out


def fastdds_multicast_discovery_port(domain_id: int) -> int:
    """RTPS well-known port of the SPDP multicast locator: PB + DG * domain + d0 with
    PB = 7400, DG = 250, d0 = 0 (DDS-RTPS 2.x, section 9.6.1.1)."""
    return 7400 + 250 * int(domain_id)


def wait_for(cond, timeout_s: float, what: str, procs=(), poll_s: float = 0.05) -> None:
    """Wait (sleeping poll_s between checks) until cond() is true; fails on a timeout or
    when one of ``procs`` exits meanwhile."""
    end = time.monotonic() + timeout_s
    while not cond():
        dead = [p for p in procs if not p.alive()]
        if dead:
            pytest.fail(f'{dead[0].name} exited ({dead[0].p.returncode}) while waiting for '
                        f'{what}:\n{dead[0].tail()}')
        if time.monotonic() > end:
            pytest.fail(f'timed out after {timeout_s:.0f} s waiting for {what}')
        time.sleep(poll_s)


# ---------------------------------------------------------------------------
# message helpers
# ---------------------------------------------------------------------------

def stamp_ns(stamp) -> int:
    return stamp.sec * NS + stamp.nanosec


def cdr_stamp_ns(data: bytes) -> int:
    """header.stamp of a serialized message starting with a std_msgs/Header (CDR: 4-byte
    encapsulation header, int32 sec, uint32 nanosec; byte order from the flag)."""
    sec, nsec = struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, 4)
    return sec * NS + nsec


# ---------------------------------------------------------------------------
# the probe node (this process)
# ---------------------------------------------------------------------------

class Probe:
    """An rclpy node in its own context on the test's domain, spun in a background thread.

    ``subscribe(name, cls, qos, raw=False)`` keeps every message as (wall time
    [time.monotonic], message or serialized bytes) in ``self.msgs[name]``, and in
    ``self.sent[name][i]`` when its writer published it (the middleware's source
    timestamp, the writer's system time, on the same time.monotonic() scale); /rosout is
    subscribed from the start (``self.logs``: (wall time of receipt, node name, text);
    ``self.log_emitted[i]``: when line i was logged, on the same time.monotonic() scale,
    from its own stamp: rcl stamps /rosout lines with the system time at the call, so
    this wall time does not include the probe's own delivery lag)."""

    def __init__(self, env: dict, name: str = 'probe'):
        import rclpy
        from rcl_interfaces.msg import Log
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from rclpy.signals import SignalHandlerOptions

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx,
                                      enable_rosout=False, start_parameter_services=False)
        self.cv = threading.Condition()
        self.msgs: dict[str, list] = {}
        self.logs: list[tuple[float, str, str]] = []
        self.log_emitted: list[float] = []
        self.sent: dict[str, list[float]] = {}
        self._subs = {}
        # rcl's rosout publishers are transient-local (depth 1000, 10 s lifespan): asking
        # for it too, the probe also gets what a node logged before the probe matched it
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
        self.node.create_subscription(Log, '/rosout', self._on_log, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            while self.ctx.ok():
                self.ex.spin_once(timeout_sec=0.1)
        except Exception:  # noqa: BLE001 - context shut down under us
            pass

    def _on_log(self, m):
        with self.cv:
            now = time.monotonic()
            self.logs.append((now, m.name, m.msg))
            self.log_emitted.append(
                now - (time.time() - (m.stamp.sec + m.stamp.nanosec * 1e-9)))
            self.cv.notify_all()

    def subscribe(self, name: str, cls, qos, raw: bool = False, key: str | None = None):
        key = key or name
        lst = self.msgs.setdefault(key, [])

        sent = self.sent.setdefault(key, [])

        def cb(m, info):
            with self.cv:
                now = time.monotonic()
                lst.append((now, m))
                sent.append(now - (time.time_ns() - info['source_timestamp']) * 1e-9)
                self.cv.notify_all()
        self._subs[key] = self.node.create_subscription(cls, name, cb, qos, raw=raw)
        return lst

    def unsubscribe(self, key: str):
        sub = self._subs.pop(key)
        self.node.destroy_subscription(sub)

    def wait_until(self, pred, timeout_s: float = WAIT_S, what: str = 'condition',
                   procs=()) -> None:
        """Wait until pred() (evaluated under the lock, re-checked at every message and
        at least every 0.2 s); fails on a timeout or if one of procs exits."""
        end = time.monotonic() + timeout_s
        with self.cv:
            while not pred():
                dead = [p for p in procs if not p.alive()]
                if dead:
                    pytest.fail(f'{dead[0].name} exited ({dead[0].p.returncode}) while waiting '
                                f'for {what}:\n{dead[0].tail()}')
                left = end - time.monotonic()
                if left <= 0:
                    pytest.fail(f'timed out after {timeout_s:.0f} s waiting for {what}')
                self.cv.wait(min(left, 0.2))

    def said(self, node: str, text: str, since: float = 0.0) -> bool:
        """A /rosout line of ``node`` containing ``text`` received after wall time ``since``."""
        return any(n == node and text in m and t >= since for t, n, m in self.logs)

    def said_at(self, node: str, text: str, since: float = 0.0) -> float | None:
        for t, n, m in self.logs:
            if n == node and text in m and t >= since:
                return t
        return None

    def emitted_at(self, node: str, text: str, since: float = 0.0) -> float | None:
        """When (time.monotonic() scale, from the line's own stamp) ``node`` logged the
        first line containing ``text`` that it logged after wall time ``since``."""
        with self.cv:
            for (_, n, m), t in zip(self.logs, self.log_emitted):
                if n == node and text in m and t >= since:
                    return t
        return None

    def call(self, srv_type, name: str, request, timeout_s: float = 30.0):
        """Call the service ``name`` from the probe (spun by its thread); its response."""
        client = self.node.create_client(srv_type, name)
        try:
            assert client.wait_for_service(timeout_sec=timeout_s), f'service {name} not found'
            fut = client.call_async(request)
            done = threading.Event()
            fut.add_done_callback(lambda _f: done.set())
            assert done.wait(timeout_s), f'no answer from {name}'
            return fut.result()
        finally:
            self.node.destroy_client(client)

    def node_names(self) -> set:
        return {n for n, _ in self.node.get_node_names_and_namespaces()}

    def graph_has(self, node_names=(), subscriptions=(), publishers=()) -> bool:
        if not set(node_names) <= self.node_names():
            return False
        for topic, who in subscriptions:
            if who not in {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}:
                return False
        for topic, who in publishers:
            if who not in {i.node_name for i in self.node.get_publishers_info_by_topic(topic)}:
                return False
        return True

    def wait_graph(self, node_names=(), subscriptions=(), publishers=(), procs=(),
                   timeout_s: float = WAIT_S):
        end = time.monotonic() + timeout_s
        while not self.graph_has(node_names, subscriptions, publishers):
            dead = [p for p in procs if not p.alive()]
            if dead:
                pytest.fail(f'{dead[0].name} exited during start-up:\n{dead[0].tail()}')
            if time.monotonic() > end:
                pytest.fail(f'graph incomplete after {timeout_s:.0f} s: nodes '
                            f'{sorted(self.node_names())}')
            with self.cv:
                self.cv.wait(0.1)

    def close(self):
        try:
            self.ex.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001
            pass
        self.node.destroy_node()
        self.ctx.try_shutdown()
        self.thread.join(5)


def reliable(depth: int = 1000):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def latched(depth: int = 1):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def best_effort(depth: int = 1000):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT)


class World:
    """Processes of one graph plus a probe, on one domain; ``close`` kills leftovers."""

    def __init__(self, tmp: Path, env: dict | None = None, probe: bool = True):
        self.tmp = Path(tmp)
        self.env = env or make_env()
        self.procs: dict[str, Proc] = {}
        self.probe = Probe(self.env) if probe else None

    def start(self, name: str, argv: list) -> Proc:
        self.procs[name] = Proc(name, argv, self.env, self.tmp)
        return self.procs[name]

    def alive(self) -> list:
        return [p for p in self.procs.values() if p.alive()]

    def stop(self, names, sig=signal.SIGINT) -> dict:
        return {n: self.procs[n].stop(sig) for n in names if n in self.procs}

    def close(self):
        for p in self.procs.values():
            if p.alive():
                p.p.kill()
                p.p.wait()
        if self.probe is not None:
            self.probe.close()


# ---------------------------------------------------------------------------
# raw CDR reading of the stack's high-rate messages (fast: no rclpy decode)
# ---------------------------------------------------------------------------

class Cdr:
    """Sequential reader of a serialized (XCDR1, little-endian) ROS 2 message: 4-byte
    encapsulation header, then fields aligned to their size relative to byte 4."""

    def __init__(self, data: bytes):
        if len(data) < 4 or data[1] != 1:
            raise ValueError('not a little-endian CDR payload')
        self.b = data
        self.o = 4

    def align(self, n: int):
        self.o += (-(self.o - 4)) % n

    def u32(self) -> int:
        self.align(4)
        v = struct.unpack_from('<I', self.b, self.o)[0]
        self.o += 4
        return v

    def skip_string(self):
        n = self.u32()
        self.o += n

    def f64(self, n: int):
        import numpy as np
        if n == 0:                      # an empty sequence has no padding either
            return np.zeros(0)
        self.align(8)
        a = np.frombuffer(self.b, '<f8', n, self.o)
        self.o += 8 * n
        return a

    def header(self) -> int:
        """std_msgs/Header: returns the stamp [ns]."""
        sec, nsec = struct.unpack_from('<iI', self.b, self.o)
        self.o += 8
        self.skip_string()
        return sec * NS + nsec


def odometry_floats(data: bytes):
    """(stamp ns, the 85 doubles of nav_msgs/Odometry: position 3, orientation xyzw 4,
    pose covariance 36, twist linear 3, angular 3, twist covariance 36)."""
    c = Cdr(data)
    t = c.header()
    c.skip_string()                     # child_frame_id
    return t, c.f64(85)


def imu_floats(data: bytes):
    """(stamp, 37 doubles of sensor_msgs/Imu: orientation 4 + cov 9, angular velocity
    3 + cov 9, linear acceleration 3 + cov 9)."""
    c = Cdr(data)
    t = c.header()
    return t, c.f64(37)


def joint_state_floats(data: bytes):
    """(stamp, names, position, velocity, effort) of sensor_msgs/JointState."""
    c = Cdr(data)
    t = c.header()
    names = []
    for _ in range(c.u32()):
        n = c.u32()
        names.append(c.b[c.o:c.o + n - 1].decode())
        c.o += n
    arrays = [c.f64(c.u32()) for _ in range(3)]
    return (t, names, *arrays)


def navsat_floats(data: bytes):
    """(stamp, 12 doubles of sensor_msgs/NavSatFix: latitude, longitude, altitude,
    position covariance 9)."""
    c = Cdr(data)
    t = c.header()
    c.o += 1                            # status.status (int8)
    c.align(2)
    c.o += 2                            # status.service (uint16)
    return t, c.f64(12)
