"""Controller in the loop (the ``replay --controller-in-the-loop`` core; no ROS import):
re-run a controller on a recording's ``odom_ned`` states and ``setpoint`` references, step
by step at the recorded ``motor_speeds`` stamps, and compare its commands with the recorded
ones.

:func:`run_controller_in_the_loop` is a pure function of a step sequence and a controller;
:class:`RecordedLoop` makes the steps from a recording with the controller node's setpoint
rule; :class:`RecordedController` is the recording's own controller node rebuilt from its
recorded parameters (quad_record.provenance, quad_control.stepper);
:func:`controller_in_the_loop` ties them together. The CLI is quad_record.replay.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np

from quad_core.types import MotorCommand, Setpoint, VehicleState
from quad_record.reader import Recording, RecordingError

__all__ = ['LoopStep', 'LoopReport', 'run_controller_in_the_loop', 'RecordedLoop',
           'make_controller', 'RecordedController', 'recorded_controller',
           'controller_in_the_loop']


@dataclass(frozen=True)
class LoopStep:
    """One recorded control step: at t_ns the controller got ``state`` (from odom_ned) and
    ``setpoint`` (the reference at t_ns) and answered ``recorded_radps`` (4,) rad/s."""
    t_ns: int
    state: VehicleState
    setpoint: Setpoint
    recorded_radps: np.ndarray


@dataclass(frozen=True)
class LoopReport:
    """Controller output - recorded motor_speeds, per rotor [rad/s]: max_abs_diff, rms_diff;
    max_abs_diff_all: over all rotors, at t_max_diff_s; n_steps compared; skipped: recorded
    commands without an odometry / setpoint at their stamp; first_s / last_s: time span;
    given a tolerance_radps: n_over steps whose largest |diff| exceeds it, the first at
    first_over_s; rotor_max_diff: the rotor (0..3) of the worst difference."""
    n_steps: int
    skipped: int
    max_abs_diff_radps: list
    rms_diff_radps: list
    max_abs_diff_all_radps: float
    t_max_diff_s: float | None
    first_s: float | None
    last_s: float | None
    tolerance_radps: float | None = None
    n_over: int = 0
    first_over_s: float | None = None
    rotor_max_diff: int | None = None


ControllerFn = Callable[[float, VehicleState, Setpoint], object]


def _as_speeds(out) -> np.ndarray:
    w = out.rotor_speeds_radps if isinstance(out, MotorCommand) else out
    w = np.asarray(w, dtype=float)
    if w.shape != (4,):
        raise ValueError(f'controller output must be 4 rotor speeds [rad/s] of shape (4,), got {w.shape}')
    return w


def run_controller_in_the_loop(steps: Iterable[LoopStep], controller: ControllerFn,
                               skipped: int = 0, tolerance_radps: float | None = None
                               ) -> LoopReport:
    """Feed every step to the controller in order and compare with the recorded commands:
    ``controller.step_ns(t_ns, state, setpoint)`` if it has one (integer nanoseconds, as
    the node steps: :class:`RecordedController`), else ``controller(t_s, state,
    setpoint)`` or ``controller.update(...)``; each returns MotorCommand or (4,) speeds.
    Pure: no ROS, no clock."""
    step_ns = getattr(controller, 'step_ns', None)
    fn = getattr(controller, 'update', controller)
    n = n_over = 0
    s2 = np.zeros(4)
    mx = np.zeros(4)
    worst, t_worst, rotor = -1.0, None, None
    first = last = first_over = None
    for st in steps:
        out = (step_ns(st.t_ns, st.state, st.setpoint) if step_ns is not None
               else fn(st.t_ns * 1e-9, st.state, st.setpoint))
        d = _as_speeds(out) - np.asarray(st.recorded_radps, dtype=float)
        n += 1
        s2 += d * d
        ad = np.abs(d)
        np.maximum(mx, ad, out=mx)
        big = float(ad.max())
        if big > worst:
            worst, t_worst, rotor = big, st.t_ns * 1e-9, int(ad.argmax())
        if tolerance_radps is not None and big > tolerance_radps:
            n_over += 1
            first_over = st.t_ns * 1e-9 if first_over is None else first_over
        first = st.t_ns * 1e-9 if first is None else first
        last = st.t_ns * 1e-9
    skipped = skipped() if callable(skipped) else skipped
    if n == 0:
        return LoopReport(0, skipped, [0.0] * 4, [0.0] * 4, 0.0, None, None, None,
                          tolerance_radps)
    return LoopReport(n, skipped, mx.tolist(), np.sqrt(s2 / n).tolist(), worst, t_worst, first,
                      last, tolerance_radps, n_over, first_over, rotor)


class _NodeReference:
    """The controller node's setpoint rule (quad_control.horizon.HorizonStore: the most
    recently received horizon covering t; its grid point, or interpolate_setpoint between
    two), reused so the harness picks exactly what the node picked."""

    def __init__(self):
        from quad_control.horizon import HorizonStore
        self.store = HorizonStore()

    def add(self, pts):
        self.store.add([p.t_ns for p in pts], [p.setpoint for p in pts])

    def at(self, t_ns: int):
        h = self.store.find(t_ns)
        return None if h is None else h.at(t_ns)


class _TimelineReference:
    """'exact': a point exactly at t; 'hold': the latest point at or before t (<= 1 s)."""

    def __init__(self, mode: str, tolerance_ns: int):
        from quad_record.monitors import SetpointTimeline
        self.mode = mode
        self.tl = SetpointTimeline(tolerance_ns)
        self._stamp = 0

    def add(self, pts):
        self._stamp += 1     # receive order decides which message is newer
        self.tl.add(self._stamp, pts)

    def at(self, t_ns: int):
        ref, how = self.tl.lookup(t_ns, 'hold' if self.mode == 'hold' else 'match')
        if ref is None or (self.mode == 'exact' and how != 'exact'):
            return None
        return ref.setpoint


class RecordedLoop:
    """Iterates the LoopSteps of a recording, replaying what the controller node saw, in
    log-time (receive) order: each ``setpoint`` horizon is stored when it arrives; each
    ``odom_ned`` state at stamp t is a control step with the reference the store gives for
    t at that moment (if none covers t yet, the newest such odometry waits for a covering
    horizon, as the node keeps it pending); the step is compared with the recorded
    ``motor_speeds`` command stamped t.

    reference: 'node' (the controller node's HorizonStore rule, default), 'exact' (a point at
    exactly t) or 'hold' (the latest point at or before t). Steps the node would have
    answered with its hold-position fallback (no covering horizon) are skipped and counted.
    rotor_speeds: the state's rotor_speeds_radps (Odometry has none): 'zeros' (what
    quad_ros.conversions gives the node, default), 'command' (the previous recorded
    command), or the name of a recorded JointState topic of measured speeds (relative to
    the namespace). Setpoints are decoded with ``vehicle`` (conversions recomputes their
    rotor speeds with its mixer). Memory: bounded (steps / commands waiting for their
    partner are dropped after 10 s of stamps)."""

    WAIT_NS = 10_000_000_000

    def __init__(self, path, namespace: str | None = None, reference: str = 'node',
                 rotor_speeds: str = 'zeros', vehicle=None, tolerance_s: float = 0.05):
        from quad_record.decode import MessageDecoder, choose_namespace
        if reference not in ('node', 'exact', 'hold'):
            raise RecordingError('bad_option', '--reference', f"must be node, exact or hold, got {reference!r}")
        self.rec = Recording(path)
        chans = self.rec.scan_channels()
        self.ns = choose_namespace(chans, namespace)
        self.reference = reference
        self.rotor_source = rotor_speeds
        self.dec = MessageDecoder(vehicle)
        self.tolerance_ns = int(round(tolerance_s * 1e9))
        self.skipped = 0
        self.rejected = 0
        need = {'odom_ned': 'nav_msgs/msg/Odometry',
                'setpoint': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
                'motor_speeds': 'sensor_msgs/msg/JointState'}
        if rotor_speeds not in ('command', 'zeros'):
            need[rotor_speeds.strip('/')] = 'sensor_msgs/msg/JointState'
        self.topics = {}
        for role, typ in need.items():
            name = f'{self.ns}/{role}'
            ch = chans.get(name) or chans.get(name.lstrip('/'))
            if ch is None:
                raise RecordingError('bad_option', path, f'no {name} topic in the recording '
                                     '(needed for --controller-in-the-loop)')
            if ch.schema_name != typ:
                raise RecordingError('unknown_type', name, f'type {ch.schema_name!r}, expected {typ}')
            self.topics[ch.topic] = role

    def _reference(self):
        if self.reference == 'node':
            return _NodeReference()
        return _TimelineReference(self.reference, self.tolerance_ns)

    def __iter__(self) -> Iterator[LoopStep]:
        ref = self._reference()
        steps: dict[int, tuple] = {}      # stamp -> (state, setpoint) built at odometry time
        cmds: dict[int, tuple] = {}       # stamp -> (recorded command, the one before it)
        measured: dict[int, np.ndarray] = {}
        pending = None                    # newest odometry without a covering horizon
        last_cmd = np.zeros(4)
        newest = 0
        out: list[LoopStep] = []

        def make_step(t, st):
            sp = ref.at(t)
            if sp is None:
                return False
            steps[t] = (st, sp)
            return True

        def pair(t):
            st, sp = steps.pop(t)
            w, prev = cmds.pop(t)
            if self.rotor_source == 'command':
                rs = prev
            elif self.rotor_source == 'zeros':
                rs = np.zeros(4)
            else:
                rs = measured.pop(t, None)
            if rs is None:
                self.skipped += 1
                return
            st = VehicleState(st.p_ned_m, st.v_frd_mps, st.q_ned_frd, st.omega_frd_radps,
                              np.array(rs, dtype=float))
            out.append(LoopStep(t, st, sp, w))

        for m in self.rec.messages(topics=set(self.topics), ordered=True):
            role = self.topics[m.channel.topic]
            try:
                msg = self.dec.msg(m)
                if role == 'setpoint':
                    _, pts = self.dec.setpoint(msg)
                    ref.add(pts)
                    if pending is not None and make_step(*pending):
                        t = pending[0]
                        pending = None
                        if t in cmds:
                            pair(t)
                    continue
                if role == 'odom_ned':
                    t, st = self.dec.odom(msg)
                    newest = max(newest, t)
                    if make_step(t, st):
                        if pending is not None and pending[0] < t:
                            pending = None
                        if t in cmds:
                            pair(t)
                    else:
                        if pending is not None:
                            self.skipped += 1   # the node keeps only the newest pending odometry
                        pending = (t, st)
                elif role == 'motor_speeds':
                    t, w = self.dec.motor_speeds(msg)
                    cmds[t] = (w, last_cmd)
                    last_cmd = w
                    if t in steps:
                        pair(t)
                else:
                    t, w = self.dec.motor_speeds(msg)
                    measured[t] = w
            except ValueError:
                self.rejected += 1      # a message the node would have rejected as well
                continue
            yield from out
            out.clear()
            # drop partners that never came (bounded memory)
            for d in (steps, cmds, measured):
                if d and len(d) > 64:
                    for k in [k for k in d if newest - k > self.WAIT_NS]:
                        del d[k]
                        if d is cmds:
                            self.skipped += 1
        yield from out
        self.skipped += len(cmds)


def make_controller(spec: str, vehicle: str = 'crazyflie', drag_aware: bool = True):
    """'se3' -> quad_control.se3.SE3Controller(load_vehicle(vehicle), None, drag_aware);
    'module.path:factory' -> factory(vehicle_params) (a callable or an object with update)."""
    from quad_core.vehicle import load_vehicle
    veh = load_vehicle(vehicle)
    if spec == 'se3':
        try:
            from quad_control.se3 import SE3Controller
        except ImportError as e:
            raise RecordingError('bad_option', '--controller', f'quad_control.se3 unavailable ({e})') from None
        return SE3Controller(veh, gains=None, drag_aware=drag_aware)
    mod, _, attr = spec.partition(':')
    if not attr or not re.match(r'^[A-Za-z_][\w.]*$', mod) or not attr.isidentifier():
        raise RecordingError('bad_option', '--controller', f"'{spec}' is not 'se3' or 'module:factory'")
    import importlib
    try:
        factory = getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise RecordingError('bad_option', '--controller', f'cannot load {spec} ({e})') from None
    return factory(veh)


class RecordedController:
    """The controller node as the recording says it ran: a
    quad_control.stepper.ControlStepper built from the node's start-up parameter record,
    each later record (an accepted run-time change) applied before the first step at or
    after its t_ns (the time it is in force from, quad_ros.param_record), and
    ``overrides`` (name -> value, e.g. a changed gain) applied over every record. ``step_ns`` is the node's control step, so on unchanged code the
    recorded commands come out again. ``vehicle``: the recorded vehicle_definition (else
    the vehicle parameter's built-in vehicle)."""

    def __init__(self, history, overrides: dict | None = None):
        from quad_control.stepper import stepper_from_parameters
        if not history:
            raise ValueError('no controller parameter record')
        self.history = list(history)
        self.overrides = dict(overrides or {})
        self.vehicle = _recorded_vehicle(self.history[0])
        unknown = sorted(set(self.overrides) - set(self.history[0].parameters))
        if unknown:
            raise RecordingError('bad_option', '--set', f'{", ".join(unknown)}: not a parameter '
                                 f'of the recorded controller')
        try:
            self.stepper = stepper_from_parameters(self._values(0), self.vehicle)
        except ValueError as e:
            raise RecordingError('bad_option', '--set', str(e)) from None
        self._next = 1
        self.changes_applied = 0

    def _values(self, i: int) -> dict:
        return {**self.history[i].parameters, **self.overrides}

    def step_ns(self, t_ns: int, state, sp):
        while self._next < len(self.history) and self.history[self._next].t_ns <= t_ns:
            self.stepper.apply(self._values(self._next), self.vehicle)
            self._next += 1
            self.changes_applied += 1
        return self.stepper.step(t_ns, state, sp)


def _recorded_vehicle(doc):
    from quad_core.vehicle import VehicleConfigError, load_vehicle, vehicle_from_dict
    try:
        d = doc.extra.get('vehicle_definition')
        if isinstance(d, dict):
            return vehicle_from_dict(d, f'{doc.node} vehicle_definition')
        return load_vehicle(str(doc.parameters.get('vehicle', 'crazyflie')))
    except VehicleConfigError as e:
        raise RecordingError('corrupt', doc.node, f'recorded vehicle: {e}') from None


def recorded_controller(path, namespace: str | None = None,
                        overrides: dict | None = None) -> RecordedController:
    """The RecordedController of the controller node of ``namespace`` (None: the only
    vehicle namespace of the recording). RecordingError when the recording has no
    controller parameter record (made before quad_flight recorded them, or by another
    tool): then name a controller (--controller se3 --vehicle ...)."""
    from quad_record.decode import choose_namespace
    from quad_record.provenance import read_provenance
    ns = choose_namespace(Recording(path).scan_channels(), namespace)
    prov = read_provenance(path)
    node = prov.find('controller', ns)
    if node is None:
        raise RecordingError('bad_option', path, f'no recorded parameters of a controller in '
                             f'namespace {ns or "/"!r} (nodes with records: '
                             f'{", ".join(prov.nodes) or "none"}): give --controller se3 '
                             '--vehicle NAME')
    return RecordedController(prov.history(node), overrides)


def controller_in_the_loop(path, controller='recorded', namespace=None, reference='node',
                           rotor_speeds='zeros', vehicle=None, tolerance_s=0.05,
                           overrides: dict | None = None,
                           max_diff_radps: float | None = None) -> tuple[LoopReport, str | None]:
    """Run ``controller`` against a recording (see RecordedLoop); returns (report,
    truncation description or None). controller: 'recorded' (default: the recording's own
    controller node, :func:`recorded_controller`, with ``overrides``), or a
    callable(t_s, state, setpoint) / an object with update or step_ns. vehicle: name/path
    or VehicleParams used to decode the setpoints (default: the recorded controller's
    vehicle, else crazyflie). max_diff_radps: the tolerance the report counts steps over."""
    from quad_core.vehicle import VehicleParams, load_vehicle
    if isinstance(controller, str):
        if controller != 'recorded':
            raise RecordingError('bad_option', '--controller', f"{controller!r}: use make_controller")
        controller = recorded_controller(path, namespace, overrides)
        vehicle = controller.vehicle if vehicle is None else vehicle
    veh = (vehicle if isinstance(vehicle, VehicleParams)
           else load_vehicle(vehicle or 'crazyflie'))
    loop = RecordedLoop(path, namespace, reference, rotor_speeds, veh, tolerance_s)
    rep = run_controller_in_the_loop(loop, controller, skipped=lambda: loop.skipped,
                                     tolerance_radps=max_diff_radps)
    trunc = loop.rec.truncation.describe() if loop.rec.truncation is not None else None
    return rep, trunc
