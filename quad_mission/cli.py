"""``quad-flight``: fly one scenario with one command and analyse the recording.

Usage::

    quad-flight                               # default scenario (takeoff_land), lockstep
    quad-flight --scenario figure8 --duration 20 --vehicle x500
    quad-flight --scenario circle --realtime --name my-circle
    quad-flight --vehicles 2 --scenario figure8
    quad-flight --list-scenarios

What it does
------------
1. Checks the command line (scenario, vehicle file, output names) before anything starts;
   a mistake is ONE line on stderr and exit status 2, never a traceback.
2. Starts the ``recorder``, ``planner_node``, ``controller_node`` and the simulator
   (``dynamics_node``) as separate processes (each its own console script with
   ``--ros-args -r __ns:=<namespace> --params-file <scenario yaml> -p ...``), or all of them
   in one process on one executor (``--composed``, :mod:`quad_mission.composed`). Node
   output goes to ``runs/<name>/logs/<node>.log``.
3. The start gate: the simulator starts paused (``paused:=true``: it publishes nothing);
   once the graph is complete (every node up, the controllers and planners subscribed, the
   recorder subscribed to every topic, the simulator's included: :func:`stack_ready`) this
   command unpauses it through its set_parameters service (:func:`open_gate`), so the
   recording is complete from t=0.
4. Flies in lockstep as fast as the graph allows (``--realtime``: the simulator steps on the
   wall clock from the first command on, control at 250 Hz, its failsafe at hover speed),
   showing the sim time of ``/clock`` on stderr. The simulator stops stepping by itself at
   ``--duration`` sim seconds (default per scenario; its ``max_sim_time_s``: the first
   state with t >= the duration is the last) and stays alive while the recorder catches
   up; then the simulator is stopped (SIGINT), then planner and controller, then the
   recorder (SIGINT, so it finishes the MCAP file). A node that does not exit in time gets
   SIGTERM, then SIGKILL.
5. Prints the analysis (quad_record.analyze) of ``runs/<name>.mcap`` and writes its figures
   to ``runs/<name>/`` (index.html, path3d.png, errors.png, motors.png).

Ctrl-C stops everything in the same order and leaves a finished recording (exit 130; a
second Ctrl-C skips the waiting). Exit status 1 when a node failed or the flight stalled;
the failed node's stderr tail is shown in one short block.

Scenarios are ROS 2 params files (quad_mission/scenarios/<name>.yaml, installed as package
data and to share/quad_flight/scenarios): ``/**/<node>: ros__parameters:`` for each node,
plus ``/**/quad_flight`` for this command (description, default duration, optional goal).
``--scenario`` also takes the path of such a file.

Multi-vehicle (``--vehicles N``): vehicle k flies in namespace /uav<k> (or /<namespace><k>)
with frame ids prefixed ``uav<k>/`` (REP-105), its start and path offset East by
``--spacing`` metres per vehicle. ONE simulator at the root simulates all of them in one
world (quad_sim.node world mode, ``vehicles:=[uav1, ...]``): it publishes
/uav<k>/odom_ned ... and the single /clock, and advances only when every vehicle's
controller has answered (common lockstep stamps); each vehicle has its own planner and
controller in its namespace, and one recorder records everything.

Discovery stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless the variable
is set.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import yaml

__all__ = ['main', 'Scenario', 'ScenarioError', 'UserError', 'load_scenario', 'list_scenarios',
           'SCENARIO_DIR', 'DEFAULT_SCENARIO', 'ROLES', 'CLI_NODE', 'NodeSpec', 'plan_nodes',
           'ros_value', 'parse_args', 'set_parameters', 'unpause_values', 'open_gate']

SCENARIO_DIR = Path(__file__).resolve().parent / 'scenarios'
DEFAULT_SCENARIO = 'takeoff_land'
#: Name of this command's own node; its params-file section holds the scenario metadata.
CLI_NODE = 'quad_flight'
MONITOR_CLOCK_TOPICS = ('/clock',)      # what this command's Monitor follows
#: role -> (console script, module, node class, node name).
ROLES = {
    'sim': ('dynamics_node', 'quad_sim.node', 'DynamicsNode', 'dynamics_node'),
    'planner': ('planner_node', 'quad_planner.node', 'PlannerNode', 'planner'),
    'controller': ('controller_node', 'quad_control.node', 'ControllerNode', 'controller'),
    'recorder': ('recorder', 'quad_record.recorder_node', 'RecorderNode', 'recorder'),
}
NODE_NAMES = {r[3]: role for role, r in ROLES.items()}
#: --set aliases -> role.
_ROLE_ALIASES = {'sim': 'sim', 'dynamics': 'sim', 'dynamics_node': 'sim', 'planner': 'planner',
                 'planner_node': 'planner', 'controller': 'controller',
                 'controller_node': 'controller', 'recorder': 'recorder'}
#: Planner parameters holding positions (in its input_frame), shifted per vehicle.
_PLANNER_POSITIONS = ('center', 'line_end', 'waypoints')

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: Control rate of --realtime runs [Hz] (lockstep runs use the scenario's, 500 Hz).
REALTIME_CONTROL_RATE_HZ = 250

#: Wall-time limits [s].
STARTUP_TIMEOUT_S = 60.0     # until the graph is complete; then until the first /clock tick
GRAPH_SETTLE_S = 0.2         # the graph complete this long before the simulator is unpaused
STALL_TIMEOUT_S = 30.0       # /clock not advancing
STOP_TIMEOUTS_S = {'sim': 5.0, 'planner': 5.0, 'controller': 5.0, 'recorder': 30.0}
TERM_TIMEOUT_S = 3.0
RECORDER_DRAIN_S = 1.0       # between stopping the stack and stopping the recorder
LOCKSTEP_HOLD_S = 0.3        # controllers frozen before the simulators are stopped


class UserError(Exception):
    """A mistake on the command line: printed as one line, exit status 2."""


class ScenarioError(UserError):
    """A scenario name or file is wrong."""


def _prog() -> str:
    return 'quad-flight'


# ---------------------------------------------------------------------------
# scenarios
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    """A scenario params file: per node name its ros__parameters, plus this command's own
    section (/**/quad_flight): description, duration_s [sim s], optional goal."""
    name: str
    path: Path
    params: dict            # node name -> {parameter: value}
    description: str = ''
    duration_s: float = 10.0
    goal_enu_m: tuple | None = None
    goal_yaw_enu_rad: float = 0.0
    goal_time_s: float = 1.0

    def node_params(self, role: str) -> dict:
        return dict(self.params.get(ROLES[role][3], {}))


def _node_name_of(key: str) -> str:
    # '/**/planner', '/**/uav1/planner', 'planner', '/planner' -> 'planner'
    return str(key).rstrip('/').split('/')[-1]


def read_params_file(path: Path) -> dict:
    """A ROS 2 params file as {node name: {parameter: value}}. Raises ScenarioError (one
    line) unless it is a mapping of node names to ``ros__parameters`` mappings."""
    try:
        with open(path, encoding='utf-8') as f:
            doc = yaml.safe_load(f)
    except OSError as e:
        raise ScenarioError(f'{path}: cannot read ({e.strerror})') from None
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f' line {mark.line + 1}:' if mark else ''
        raise ScenarioError(f'{path}:{where} not valid YAML') from None
    if not isinstance(doc, dict) or not doc:
        raise ScenarioError(f'{path}: must map node names (e.g. /**/planner) to '
                            'ros__parameters')
    out = {}
    for key, section in doc.items():
        if not isinstance(section, dict) or set(section) != {'ros__parameters'} \
                or not isinstance(section['ros__parameters'], dict):
            raise ScenarioError(f'{path}: {key}: must hold exactly one mapping '
                                "'ros__parameters'")
        out.setdefault(_node_name_of(key), {}).update(section['ros__parameters'])
    return out


def _scenario_from_file(name: str, path: Path) -> Scenario:
    params = read_params_file(path)
    unknown = sorted(set(params) - set(NODE_NAMES) - {CLI_NODE})
    if unknown:
        raise ScenarioError(f'{path}: unknown node {unknown[0]!r} (known: '
                            f'{", ".join([CLI_NODE, *NODE_NAMES])})')
    meta = dict(params.pop(CLI_NODE, {}))
    known_meta = {'description', 'duration_s', 'goal_enu_m', 'goal_yaw_enu_rad', 'goal_time_s'}
    bad = sorted(set(meta) - known_meta)
    if bad:
        raise ScenarioError(f'{path}: {CLI_NODE}: unknown parameter {bad[0]!r} (known: '
                            f'{", ".join(sorted(known_meta))})')

    def number(key, default, positive=False):
        v = meta.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or (positive and v <= 0):
            raise ScenarioError(f'{path}: {CLI_NODE}: {key} must be a finite number'
                                f'{" > 0" if positive else ""}, got {v!r}')
        return float(v)

    goal = meta.get('goal_enu_m')
    if goal is not None:
        if not (isinstance(goal, list) and len(goal) == 3
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in goal)):
            raise ScenarioError(f'{path}: {CLI_NODE}: goal_enu_m must be [x, y, z] (ENU, m)')
        goal = tuple(float(x) for x in goal)
    return Scenario(name=name, path=path, params=params,
                    description=str(meta.get('description', '')),
                    duration_s=number('duration_s', 10.0, positive=True), goal_enu_m=goal,
                    goal_yaw_enu_rad=number('goal_yaw_enu_rad', 0.0),
                    goal_time_s=number('goal_time_s', 1.0))


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob('*.yaml'))


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a params file by path (ScenarioError otherwise)."""
    p = Path(name_or_path)
    if p.suffix in ('.yaml', '.yml') or os.sep in name_or_path:
        if not p.is_file():
            raise ScenarioError(f'{name_or_path}: no such scenario file')
        return _scenario_from_file(p.stem, p.resolve())
    f = SCENARIO_DIR / f'{name_or_path}.yaml'
    if not f.is_file():
        raise ScenarioError(f"unknown scenario {name_or_path!r} (known: "
                            f"{', '.join(scenario_names())}; or give a params file path)")
    return _scenario_from_file(name_or_path, f)


def list_scenarios() -> list[Scenario]:
    return [load_scenario(n) for n in scenario_names()]


# ---------------------------------------------------------------------------
# the node plan
# ---------------------------------------------------------------------------

def ros_value(v) -> str:
    """A Python value as a ``-p name:=value`` string (rcl parses it as YAML)."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(ros_value(x) for x in v) + ']'
    s = str(v)
    try:
        plain = yaml.safe_load(s) == s and s.strip() == s and ',' not in s and s != ''
    except yaml.YAMLError:
        plain = False
    return s if plain else "'" + s.replace("'", "''") + "'"


@dataclass(frozen=True)
class NodeSpec:
    """One node to run: its role, namespace ('' = root), the params file and -p overrides
    (name -> value), and any extra remaps ('from:=to')."""
    role: str
    namespace: str
    params_file: Path
    overrides: tuple = ()
    remaps: tuple = ()

    @property
    def node_name(self) -> str:
        return ROLES[self.role][3]

    @property
    def label(self) -> str:
        return f'{self.namespace.strip("/")}/{self.node_name}'.strip('/').replace('/', '.')

    @property
    def fqn(self) -> str:
        ns = self.namespace.rstrip('/')
        return f'{ns}/{self.node_name}' if ns else f'/{self.node_name}'

    def ros_args(self) -> list[str]:
        a = ['--ros-args', '-r', f'__ns:={self.namespace or "/"}',
             '--params-file', str(self.params_file)]
        for r in self.remaps:
            a += ['-r', r]
        for k, v in self.overrides:
            a += ['-p', f'{k}:={ros_value(v)}']
        return a


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of the run: namespace ('' or '/uav1'), frame prefix, offset East [m]."""
    namespace: str
    frame_prefix: str
    offset_east_m: float

    @property
    def name(self) -> str:
        """The vehicle's name in the simulator's world mode ('uav1'; '' for one vehicle)."""
        return self.namespace.strip('/')


def _shift_positions(values: dict, frame: str, east_m: float) -> dict:
    """Planner position parameters shifted ``east_m`` metres East (in their input_frame:
    NED y or ENU x)."""
    out = {}
    axis = 1 if frame == 'ned' else 0
    for k in _PLANNER_POSITIONS:
        if k in values:
            a = [float(x) for x in values[k]]
            for i in range(axis, len(a), 3):
                a[i] += east_m
            out[k] = a
    return out


def plan_vehicles(n: int, namespace: str, spacing_m: float) -> list[Vehicle]:
    ns = namespace.strip('/')
    if n == 1:
        return [Vehicle(f'/{ns}' if ns else '', f'{ns}/' if ns else '', 0.0)]
    base = ns or 'uav'
    return [Vehicle(f'/{base}{k}', f'{base}{k}/', (k - 1) * spacing_m) for k in range(1, n + 1)]


def _hover_speed_radps(vehicle: str) -> float:
    from quad_core.vehicle import load_vehicle
    return float(load_vehicle(vehicle).hover_rotor_speed_radps)


def plan_nodes(scenario: Scenario, vehicles: list[Vehicle], vehicle: str, *, realtime: bool,
               record: bool, output: Path | None, overwrite: bool,
               extra: dict | None = None, duration_s: float | None = None) -> list[NodeSpec]:
    """The nodes of a run, in start order: recorder, per vehicle planner and controller,
    then the ONE simulator. It starts paused (the start gate, see :func:`run`) and, given
    ``duration_s``, stops stepping by itself at that sim time (max_sim_time_s). One
    vehicle: the simulator in the vehicle's namespace; several: one world-mode simulator
    at the root simulating all of them (``vehicles`` = their names, one /clock)."""
    extra = extra or {}
    specs = []
    pf = scenario.path
    if record:
        ov = {'output': str(output), 'overwrite': bool(overwrite), 'use_sim_time': True,
              # Catch the topics of nodes started after the recorder quickly.
              'discovery_period_s': 0.1, **extra.get('recorder', {})}
        specs.append(NodeSpec('recorder', '', pf, tuple(ov.items())))
    sim_p = scenario.node_params('sim')
    pl_p = scenario.node_params('planner')
    frame = pl_p.get('input_frame', 'ned')
    for v in vehicles:
        pov = {'vehicle': vehicle}
        cov = {'vehicle': vehicle}
        if v.frame_prefix:          # their published frames, like the simulator's (REP-105)
            pov['frame_prefix'] = cov['frame_prefix'] = v.frame_prefix
        if v.offset_east_m:
            from quad_planner.node import PARAMETERS, ned_default
            full = {k: pl_p.get(k, ned_default(k, frame)) for k in _PLANNER_POSITIONS
                    if k in PARAMETERS}
            pov.update(_shift_positions(full, frame, v.offset_east_m))
        if realtime:
            # Python nodes at 500 Hz do not keep up with the wall clock on a 2-core machine
            # (late commands destabilise the vehicle): control at 250 Hz, the planner's
            # setpoint grid with it (override both with --set).
            pov['horizon_dt'] = 1.0 / REALTIME_CONTROL_RATE_HZ
        pov.update(extra.get('planner', {}))
        cov.update(extra.get('controller', {}))
        specs.append(NodeSpec('planner', v.namespace, pf, tuple(pov.items())))
        specs.append(NodeSpec('controller', v.namespace, pf, tuple(cov.items())))
    sov = {'vehicle': vehicle, 'paused': True}
    if duration_s is not None:
        sov['max_sim_time_s'] = float(duration_s)
    if len(vehicles) > 1:
        x0, y0, z0 = (float(sim_p.get(f'initial_{a}_ned_m', 0.0)) for a in 'xyz')
        sov['vehicles'] = [v.name for v in vehicles]
        sov['initial_positions_ned_m'] = [c for v in vehicles
                                          for c in (x0, y0 + v.offset_east_m, z0)]
        sim_ns = ''
    else:
        sim_ns = vehicles[0].namespace
        if vehicles[0].frame_prefix:
            sov['frame_prefix'] = vehicles[0].frame_prefix
    if realtime:
        sov['mode'] = 'realtime'
        sov['real_time_factor'] = 1.0
        # A command later than failsafe_timeout_s (a loaded machine; in world mode a
        # vehicle whose controller has not answered yet) gives the failsafe command: at
        # hover speed instead of motors off, so the vehicle does not drop meanwhile.
        sov['failsafe_mode'] = 'idle'
        sov['failsafe_idle_speed_radps'] = _hover_speed_radps(vehicle)
        sov['control_rate_hz'] = REALTIME_CONTROL_RATE_HZ
    sov.update(extra.get('sim', {}))
    specs.append(NodeSpec('sim', sim_ns, pf, tuple(sov.items())))
    return specs


# ---------------------------------------------------------------------------
# processes
# ---------------------------------------------------------------------------

def _executable(role: str) -> list[str]:
    """The role's console script next to this Python (a venv or colcon install), else on
    PATH, else ``python -m <module>``."""
    exe, module = ROLES[role][0], ROLES[role][1]
    here = Path(sys.executable).parent
    for cand in (here / exe, Path(sys.argv[0]).resolve().parent / exe):
        if cand.is_file() and os.access(cand, os.X_OK):
            return [str(cand)]
    found = shutil.which(exe)
    return [found] if found else [sys.executable, '-m', module]


def _parent_death_signal():
    """A preexec_fn that makes a child get SIGTERM when quad-flight dies (Linux
    PR_SET_PDEATHSIG; SIGTERM lets the recorder finish its file), or None elsewhere. The
    libc function is looked up here, in the parent: the forked child (of a process with DDS
    threads) then only calls it."""
    try:
        import ctypes
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    sig = int(signal.SIGTERM)
    return lambda: prctl(1, sig)     # 1 = PR_SET_PDEATHSIG


@dataclass
class Child:
    """A started process running one node (or, composed, all of them)."""
    name: str
    roles: tuple            # roles of the nodes it runs
    argv: list
    log_path: Path
    namespace: str = ''
    proc: subprocess.Popen | None = None
    stopping: bool = False
    frozen: bool = False
    log_file: object = None

    def start(self, env: dict):
        self.log_file = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=self.log_file,
                                     stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                     preexec_fn=_parent_death_signal())

    @property
    def returncode(self):
        return None if self.proc is None else self.proc.poll()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig):
        if self.proc is not None and self.proc.poll() is None:
            try:
                if self.frozen and sig != signal.SIGSTOP:
                    self.proc.send_signal(signal.SIGCONT)   # a stopped process takes no signal
                    self.frozen = False
                self.proc.send_signal(sig)
                if sig == signal.SIGSTOP:
                    self.frozen = True
            except ProcessLookupError:
                pass

    def tail(self, n: int = 12) -> str:
        try:
            lines = self.log_path.read_text(encoding='utf-8', errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(lines[-n:])

    def close(self):
        if self.log_file is not None:
            self.log_file.close()
            self.log_file = None


def _wait_exit(children: list, timeout_s: float, hurry) -> bool:
    """Wait until every child has exited (True) or timeout / hurry() (False)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if not any(c.running for c in children):
            return True
        if hurry():
            return False
        time.sleep(0.02)
    return not any(c.running for c in children)


def hold_lockstep(children: list[Child], hurry=lambda: False, freeze: bool = True) -> None:
    """Give the recorder LOCKSTEP_HOLD_S to receive everything the simulator published
    while the simulator is alive but not stepping (a simulator that exits takes the states
    a slow subscriber has not received yet with it). ``freeze``: first freeze (SIGSTOP)
    the controllers, so a lockstep simulator stops stepping at once (an interrupted run;
    LOCKSTEP_HOLD_S is shorter than its failsafe_timeout_s, 0.5 s, after which it would
    step on by itself); not needed when it stopped itself at max_sim_time_s."""
    if not any('recorder' in c.roles and c.running for c in children):
        return
    ctrls = [c for c in children if c.roles == ('controller',) and c.running] if freeze else []
    if freeze and not ctrls:
        return
    for c in ctrls:
        c.signal(signal.SIGSTOP)
    end = time.monotonic() + LOCKSTEP_HOLD_S
    while time.monotonic() < end and not hurry():
        time.sleep(0.02)


def stop_children(groups: list[list[Child]], hurry=lambda: False, timeouts=None) -> None:
    """Stop children group by group: SIGINT, then SIGTERM, then SIGKILL for the ones that
    do not exit in time. ``hurry()`` true (a second Ctrl-C) skips the SIGINT grace. Before
    the recorder is stopped it gets RECORDER_DRAIN_S to write what is still queued (it is
    the slowest subscriber, and stops taking messages at SIGINT)."""
    for gi, group in enumerate(groups):
        live = [c for c in group if c.running]
        if not live:
            continue
        if gi > 0 and any('recorder' in c.roles for c in live):
            end = time.monotonic() + RECORDER_DRAIN_S
            while time.monotonic() < end and not hurry() and all(c.running for c in live):
                time.sleep(0.05)
        for c in live:
            if not c.stopping:      # one SIGINT each: a second one may cut its shutdown short
                c.stopping = True
                c.signal(signal.SIGINT)
        t = max((timeouts or STOP_TIMEOUTS_S).get(r, 5.0) for c in live for r in c.roles)
        if _wait_exit(live, t, hurry):
            continue
        for c in live:
            c.signal(signal.SIGTERM)
        if _wait_exit(live, TERM_TIMEOUT_S, lambda: False):
            continue
        for c in live:
            if c.running:
                c.proc.kill()
                c.proc.wait()


# ---------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------

@dataclass
class _Interrupt:
    count: int = 0

    def __call__(self, signum, frame):
        self.count += 1


class Progress:
    """Sim-time progress on stderr: one line rewritten on a terminal, else a line every
    ``period_s`` of wall time."""

    def __init__(self, label: str, duration_s: float, stream=sys.stderr, period_s: float = 2.0):
        self.label, self.duration_s, self.stream = label, duration_s, stream
        self.tty = hasattr(stream, 'isatty') and stream.isatty()
        self.period_s = 0.2 if self.tty else period_s
        self._last = -math.inf
        self._t0 = time.monotonic()
        self._shown = False

    def update(self, sim_s: float | None, force: bool = False):
        now = time.monotonic()
        if not force and now - self._last < self.period_s:
            return
        self._last = now
        wall = now - self._t0
        if sim_s is None:
            text = f'{self.label}: starting ({wall:.1f} s)'
        else:
            text = (f'{self.label}: sim {sim_s:6.2f} / {self.duration_s:.2f} s, wall '
                    f'{wall:5.1f} s')
        if self.tty:
            self.stream.write('\r' + text.ljust(60))
        else:
            self.stream.write(text + '\n')
        self.stream.flush()
        self._shown = True

    def close(self):
        if self.tty and self._shown:
            self.stream.write('\n')
            self.stream.flush()


class Monitor:
    """This command's own small node: sim time of the clock topic(s), the gate (unpausing
    the simulator, :meth:`set_parameters`) and the goal of the 'goal' scenario."""

    def __init__(self, clock_topics=MONITOR_CLOCK_TOPICS):
        import rclpy
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock

        from quad_ros.qos import CLOCK_SUB_QOS
        self.node = Node(CLI_NODE, start_parameter_services=False)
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


def _utc_stamp() -> str:
    return datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')


def _output_paths(out_dir: Path, name: str | None, scenario: str,
                  overwrite: bool) -> tuple[str, Path, Path]:
    """(name, mcap path, figure/log dir). An explicit name that exists is refused unless
    overwrite; a default name gets a -2, -3 ... suffix instead."""
    if name is not None:
        if not name or '/' in name or name in ('.', '..'):
            raise UserError(f'--name {name!r}: must be a plain file name (no /)')
        name = name[:-5] if name.endswith('.mcap') else name
        mcap, d = out_dir / f'{name}.mcap', out_dir / name
        if not overwrite:
            for p in (mcap, d):
                if p.exists():
                    raise UserError(f'{p} exists: choose another --name or pass --overwrite')
        return name, mcap, d
    base = f'{scenario}-{_utc_stamp()}'
    cand, k = base, 1
    while (out_dir / f'{cand}.mcap').exists() or (out_dir / cand).exists():
        k += 1
        cand = f'{base}-{k}'
    return cand, out_dir / f'{cand}.mcap', out_dir / cand


def _parse_set(items: list[str]) -> dict:
    """--set node.param=value (YAML value) -> {role: {param: value}}."""
    out: dict = {}
    for it in items:
        key, sep, raw = it.partition('=')
        node, dot, param = key.partition('.')
        if not sep or not dot or not param or node not in _ROLE_ALIASES:
            raise UserError(f'--set {it!r}: expected NODE.PARAM=VALUE with NODE one of '
                            'sim, planner, controller, recorder')
        try:
            value = yaml.safe_load(raw) if raw != '' else ''
        except yaml.YAMLError:
            raise UserError(f'--set {it!r}: value is not valid YAML') from None
        out.setdefault(_ROLE_ALIASES[node], {})[param] = value
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=_prog(), description='Fly one scenario in lockstep simulation, record it to '
        'runs/<name>.mcap and print its analysis.',
        epilog='Exit status: 0 flown and analysed, 1 a node failed or the flight stalled, '
               '2 command-line mistake, 130 interrupted (the recording is finished).')
    p.add_argument('--scenario', default=DEFAULT_SCENARIO,
                   help=f'scenario name or params file (default {DEFAULT_SCENARIO}; '
                        'see --list-scenarios)')
    p.add_argument('--vehicle', default='crazyflie',
                   help='built-in vehicle (crazyflie, x500) or vehicle YAML file')
    p.add_argument('--duration', type=float, metavar='S',
                   help='sim seconds to fly (default: the scenario\'s)')
    p.add_argument('--namespace', default='', help='ROS namespace of the vehicle (with '
                   '--vehicles N: the prefix of <namespace>1..N, default uav)')
    p.add_argument('--realtime', action='store_true',
                   help='step the simulator on the wall clock (1x) instead of lockstep '
                        f'(control at {REALTIME_CONTROL_RATE_HZ} Hz)')
    p.add_argument('--composed', action='store_true',
                   help='run all nodes in one process on one executor')
    p.add_argument('--vehicles', type=int, default=1, metavar='N',
                   help='number of vehicles (namespaces uav1..uavN)')
    p.add_argument('--spacing', type=float, default=3.0, metavar='M',
                   help='East offset between vehicles [m] (default 3)')
    p.add_argument('--record', action=argparse.BooleanOptionalAction, default=True,
                   help='record to runs/<name>.mcap and analyse it (default on)')
    p.add_argument('--name', help='recording name (default <scenario>-<UTC time>)')
    p.add_argument('--out-dir', default='runs', metavar='DIR',
                   help='directory of recordings (default ./runs)')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing recording of the same --name')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='override a node parameter, e.g. --set planner.speed_mps=1.5 '
                        '(repeatable)')
    p.add_argument('--no-figures', action='store_true', help='skip the analysis figures')
    p.add_argument('--list-scenarios', action='store_true', help='list scenarios and exit')
    return p


@dataclass
class RunConfig:
    """Everything the command line decided (checked)."""
    scenario: Scenario
    vehicle_arg: str
    duration_s: float
    vehicles: list
    realtime: bool
    composed: bool
    record: bool
    name: str
    mcap: Path | None
    run_dir: Path
    overwrite: bool
    extra: dict = field(default_factory=dict)
    figures: bool = True


def parse_args(argv) -> RunConfig | None:
    """Parse and check the command line. Returns None after --list-scenarios; raises
    UserError for a mistake (argparse itself exits 2 for syntax errors)."""
    a = build_parser().parse_args(argv)
    if a.list_scenarios:
        for s in list_scenarios():
            print(f'{s.name:14s} {s.duration_s:6.1f} s  {s.description}')
        return None
    sc = load_scenario(a.scenario)
    from quad_core.vehicle import VehicleConfigError, load_vehicle
    vehicle_arg = a.vehicle
    try:
        load_vehicle(vehicle_arg)
    except VehicleConfigError as e:
        raise UserError(f'--vehicle: {e}') from None
    if Path(vehicle_arg).suffix or os.sep in vehicle_arg:
        vehicle_arg = str(Path(vehicle_arg).resolve())
    dur = sc.duration_s if a.duration is None else a.duration
    if not (math.isfinite(dur) and dur > 0):
        raise UserError(f'--duration must be a number of seconds > 0, got {a.duration}')
    if not 1 <= a.vehicles <= 16:
        raise UserError(f'--vehicles must be 1..16, got {a.vehicles}')
    if not (math.isfinite(a.spacing) and a.spacing >= 0):
        raise UserError(f'--spacing must be >= 0 m, got {a.spacing}')
    ns = a.namespace.strip()
    if ns and not all(part and (part[0].isalpha() or part[0] == '_')
                      and all(c.isalnum() or c == '_' for c in part)
                      for part in ns.strip('/').split('/')):
        raise UserError(f'--namespace {a.namespace!r}: not a valid ROS namespace '
                        '(letters, digits, _; parts separated by /)')
    extra = _parse_set(a.set)
    out_dir = Path(a.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f'--out-dir {out_dir}: exists and is not a directory')
    if a.record:
        name, mcap, run_dir = _output_paths(out_dir, a.name, sc.name, a.overwrite)
    else:
        name = a.name or f'{sc.name}-{_utc_stamp()}'
        mcap, run_dir = None, out_dir / name
    return RunConfig(scenario=sc, vehicle_arg=vehicle_arg, duration_s=float(dur),
                     vehicles=plan_vehicles(a.vehicles, ns, a.spacing), realtime=a.realtime,
                     composed=a.composed, record=a.record, name=name, mcap=mcap,
                     run_dir=run_dir, overwrite=a.overwrite, extra=extra,
                     figures=not a.no_figures)


def _make_children(cfg: RunConfig, specs: list[NodeSpec], logs: Path) -> list[Child]:
    """The processes, in start order: separate processes (recorder, planners, controllers,
    the simulator, which starts paused), or one composed process running all nodes."""
    if cfg.composed:
        import json
        doc = [{'role': s.role, 'args': s.ros_args()} for s in specs]
        doc.append({'role': 'watch', 'node': CLI_NODE, 'topics': list(MONITOR_CLOCK_TOPICS)})
        argv = [sys.executable, '-m', 'quad_mission.composed', json.dumps(doc)]
        roles = tuple(dict.fromkeys(s.role for s in specs))
        return [Child('composed', roles, argv, logs / 'composed.log')]
    return [Child(s.label, (s.role,), _executable(s.role) + s.ros_args(), logs / f'{s.label}.log',
                  namespace=s.namespace) for s in specs]


def _stop_groups(children: list[Child]) -> list[list[Child]]:
    """Shutdown order: simulator, then planners and controllers, then the recorder."""
    by = lambda roles: [c for c in children if set(c.roles) & roles]  # noqa: E731
    if any(c.name == 'composed' for c in children):
        return [children]
    return [g for g in (by({'sim'}), by({'planner', 'controller'}), by({'recorder'})) if g]


#: The simulator's state topics (relative; per vehicle in world mode), their types and
#: quad_ros.qos profiles.
SIM_TOPICS = (('odom_ned', 'nav_msgs.msg', 'Odometry', 'STATE_QOS'),
              ('odom', 'nav_msgs.msg', 'Odometry', 'STATE_QOS'),
              ('imu', 'sensor_msgs.msg', 'Imu', 'STATE_QOS'),
              ('gps', 'sensor_msgs.msg', 'NavSatFix', 'STATE_QOS'))


def sim_topics(specs: list[NodeSpec]) -> list[tuple[str, str, str, str]]:
    """(absolute topic, module, type, qos name) of everything the simulator(s) of ``specs``
    publish: per vehicle (its ``vehicles`` in world mode) the state topics, and /clock."""
    out = []
    for s in specs:
        if s.role == 'sim':
            ns = s.namespace.rstrip('/')
            names = dict(s.overrides).get('vehicles') or ['']
            for v in names:
                base = f'{ns}/{v}' if v else ns
                out += [(f'{base}/{t}', m, c, q) for t, m, c, q in SIM_TOPICS]
            out.append(('/clock', 'rosgraph_msgs.msg', 'Clock', 'CLOCK_PUB_QOS'))
    return out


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
    try:
        end = time.monotonic() + timeout_s
        while not cli.service_is_ready():
            if abort():
                return 'aborted'
            if time.monotonic() > end:
                return f'{node_fqn}/set_parameters not available after {timeout_s:.0f} s'
            spin_once(0.05)
        fut = cli.call_async(SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
        while not fut.done():
            if abort():
                return 'aborted'
            if time.monotonic() > end:
                return f'{node_fqn}/set_parameters did not answer within {timeout_s:.0f} s'
            spin_once(0.05)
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
            print(f'{_prog()}: warning: the node graph is still incomplete after '
                  f'{STARTUP_TIMEOUT_S:.0f} s; starting the simulation anyway', file=sys.stderr)
            break
    values = unpause_values(monitor.node, [t for t, *_ in sim_topics(specs)])
    return monitor.set_parameters(sim.fqn, values, STARTUP_TIMEOUT_S, abort)


def _failed_block(c: Child) -> str:
    rc = c.returncode
    why = f'exit status {rc}' if rc is not None and rc >= 0 else f'killed by signal {-rc}'
    tail = c.tail()
    body = '\n'.join('    ' + line for line in tail.splitlines()) if tail else '    (no output)'
    return f'{_prog()}: {c.name} failed ({why}); last lines of {c.log_path}:\n{body}'


def _startup_mistake(c: Child) -> str | None:
    """A node's own one-line start-up error (exit status 2), if that is what happened."""
    if c.returncode != 2:
        return None
    lines = [ln for ln in c.tail(5).splitlines() if 'error' in ln.lower()]
    if not lines:
        return None
    # '<node>: error: <what>' -> '<node>: <what>'
    return re.sub(r'^(\S+): error: ', r'\1: ', lines[-1].strip())


def run(cfg: RunConfig) -> int:
    """Fly ``cfg`` (processes, progress, shutdown), then analyse. Returns the exit status."""
    from quad_ros.common import default_localhost_discovery
    default_localhost_discovery()
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    logs = cfg.run_dir / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    if cfg.mcap is not None:
        cfg.mcap.parent.mkdir(parents=True, exist_ok=True)
    specs = plan_nodes(cfg.scenario, cfg.vehicles, cfg.vehicle_arg, realtime=cfg.realtime,
                       record=cfg.record, output=cfg.mcap, overwrite=cfg.overwrite,
                       extra=cfg.extra, duration_s=cfg.duration_s)
    children = _make_children(cfg, specs, logs)
    interrupt = _Interrupt()
    old = {s: signal.signal(s, interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    label = cfg.scenario.name + (f' x{len(cfg.vehicles)}' if len(cfg.vehicles) > 1 else '')
    progress = Progress(label, cfg.duration_s)
    reason, failed = 'done', []
    monitor = None
    t_wall0 = time.monotonic()
    sim_end_s = None
    duration_ns = int(round(cfg.duration_s * 1e9))
    last_t = None

    def unexpected_exits():
        return [c for c in children if c.proc is not None and c.returncode is not None
                and not c.stopping]

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    try:
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        monitor = Monitor()
        goal_to = list(cfg.vehicles) if cfg.scenario.goal_enu_m is not None else []
        for v in goal_to:
            monitor.goal_publisher(v.namespace)
        for c in children:
            c.start(env)
        if not cfg.composed:          # (quad_mission.composed opens the gate itself)
            gate = open_gate(monitor, specs, lambda: interrupt.count or unexpected_exits())
            if gate not in (None, 'aborted'):      # (aborted: the loop below tells why)
                reason = 'gate'
                print(f'{_prog()}: error: cannot start the simulation: {gate}', file=sys.stderr)
        goal_ns = (int(round(cfg.scenario.goal_time_s * 1e9))
                   if cfg.scenario.goal_enu_m is not None else None)
        last_change = time.monotonic()
        while reason == 'done':
            if interrupt.count:
                reason = 'interrupted'
                break
            failed = unexpected_exits()
            if failed:
                reason = 'failed'
                break
            monitor.spin_once(0.05)
            t = monitor.min_ns
            progress.update(None if t is None else t * 1e-9)
            now = time.monotonic()
            if t != last_t:
                last_t, last_change = t, now
            elif now - last_change > (STARTUP_TIMEOUT_S if t is None else STALL_TIMEOUT_S):
                reason = 'stalled'
                break
            if goal_ns is not None and t is not None and t >= goal_ns:
                g = cfg.scenario.goal_enu_m
                for v in list(goal_to):
                    if monitor.send_goal(v.namespace, (g[0] + v.offset_east_m, g[1], g[2]),
                                         cfg.scenario.goal_yaw_enu_rad, v.frame_prefix):
                        goal_to.remove(v)
                if not goal_to:
                    goal_ns = None
            if t is not None and t >= duration_ns:
                break
        sim_end_s = None if monitor.min_ns is None else monitor.min_ns * 1e-9
        if sim_end_s is not None:
            progress.update(sim_end_s, force=True)
    finally:
        progress.close()
        if not cfg.composed and reason == 'done':
            # The simulator stopped by itself at the duration (max_sim_time_s), alive.
            hold_lockstep(children, lambda: interrupt.count > 1, freeze=False)
        elif not cfg.composed and not cfg.realtime:
            hold_lockstep(children, lambda: interrupt.count > 1)
        stop_children(_stop_groups(children), lambda: interrupt.count > 1)
        if monitor is not None:
            monitor.close()
        rclpy.try_shutdown()
        for c in children:
            c.close()
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t_wall0
    err = sys.stderr
    failed = failed + [c for c in children if c.returncode not in (0, None) and c not in failed]
    if reason == 'failed':
        mistakes = [m for m in (_startup_mistake(c) for c in failed) if m]
        if mistakes and last_t is None:
            print(f'{_prog()}: error: {mistakes[0]}', file=err)
            return EXIT_USAGE
    for c in failed:
        print(_failed_block(c), file=err)
    if reason == 'stalled':
        limit = STARTUP_TIMEOUT_S if last_t is None else STALL_TIMEOUT_S
        print(f'{_prog()}: error: the flight stalled: /clock did not advance for {limit:.0f} s '
              f'of wall time (node logs: {logs})', file=err)
    flown = f'{sim_end_s:.2f}' if sim_end_s is not None else '0'
    print(f'{_prog()}: {reason}: flew {flown} sim s in {wall:.1f} s wall '
          f'({len(children)} process{"es" if len(children) > 1 else ""}); node logs: {logs}',
          file=err)
    status = {'done': EXIT_OK, 'interrupted': EXIT_INTERRUPTED}.get(reason, EXIT_FAILED)
    if failed and status == EXIT_OK:
        status = EXIT_FAILED
    if cfg.mcap is None:
        return status
    if not cfg.mcap.exists():
        print(f'{_prog()}: error: no recording was written ({cfg.mcap})', file=err)
        return status or EXIT_FAILED
    if status != EXIT_OK:
        print(f'{_prog()}: recording: {cfg.mcap} (analyse it with: analyze {cfg.mcap} -o '
              f'{cfg.run_dir}/analysis)', file=err)
        return status
    return _analyse(cfg)


def _analyse(cfg: RunConfig) -> int:
    """Print the analysis of the recording (each vehicle) and write its figures."""
    from quad_core.vehicle import VehicleConfigError
    from quad_record.analyze import AnalysisOptions, analyze_recording, format_report
    from quad_record.reader import RecordingError
    status = EXIT_OK
    for v in cfg.vehicles:
        opts = AnalysisOptions(vehicle=cfg.vehicle_arg, namespace=v.namespace or None,
                               progress=False)
        try:
            rep = analyze_recording(cfg.mcap, opts)
        except (RecordingError, VehicleConfigError) as e:
            print(f'{_prog()}: error: analysis failed: {e}', file=sys.stderr)
            return EXIT_FAILED
        print(format_report(rep))
        print()
        if not rep.complete:
            status = EXIT_FAILED
        if cfg.figures:
            out = cfg.run_dir / v.namespace.strip('/') if v.namespace and len(cfg.vehicles) > 1 \
                else cfg.run_dir
            try:
                from quad_record import plots
                plots.write_report_figures(rep, out, overwrite=True)
                print(f'figures: {out / "index.html"}')
            except (OSError, ImportError) as e:
                print(f'{_prog()}: warning: figures not written: {e}', file=sys.stderr)
    return status


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cfg = parse_args(argv)
        if cfg is None:
            return EXIT_OK
        return run(cfg)
    except UserError as e:
        print(f'{_prog()}: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f'{_prog()}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == '__main__':
    sys.exit(main())
