"""quad_record.metrics: what a flight's recording says, in one streaming pass with
bounded memory (the second layer: decode -> metrics -> report and plots -> CLI).

The monitors (topic rates and gaps, tracking against the setpoint timeline, motor
saturation, ground contacts, timing) each take decoded messages and give a frozen report;
``FlightAnalyzer`` feeds them, ``analyze_recording`` runs it over a file and returns the
``AnalysisReport`` (with ``to_dict`` / ``to_json``). What each metric means: the
docstring of quad_record.analyze."""
from __future__ import annotations

import math
import struct
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from quad_record.decode import (ROLE_TYPES, FastDecoder, MessageDecoder, choose_namespace,
                                split_topic)
from quad_record.monitors import (WALL_NS_MIN, Decimator, GroundMonitor, GroundReport,
                                  MotorMonitor, MotorReport, ScalarErrorReport, TimingMonitor,
                                  TimingReport, TopicMonitor, TopicReport, TrackingMonitor,
                                  TrackingReport, VectorErrorReport)
from quad_record.reader import ChannelInfo, Progress, RawMessage, Recording, RecordingError

JSON_SCHEMA = 'quad_flight.analysis/2'
@dataclass(frozen=True)
class AnalysisOptions:
    """vehicle: name/path for quad_core.vehicle.load_vehicle, or 'infer' (rotor limits
    from the data); rotor_min/max_radps override the vehicle's; sat_tol: saturation band
    as a fraction of the speed range; match_tolerance_s: setpoint matching tolerance;
    namespace: the vehicle namespace (None: the only one with odom_ned); fast_decode: decode
    the stack messages with FastDecoder (False: MessageDecoder, exact but ~10x slower)."""
    vehicle: str = 'crazyflie'
    rotor_min_radps: float | None = None
    rotor_max_radps: float | None = None
    sat_tol: float = 0.005
    match_tolerance_s: float = 0.05
    namespace: str | None = None
    contact_height_m: float = 0.01
    crash_speed_mps: float = 1.0
    crash_tilt_deg: float = 60.0
    series_cap: int = 4000
    progress: bool | None = None
    fast_decode: bool = True


@dataclass(frozen=True)
class FlightSeries:
    """Decimated series for the figures (NED, SI). Arrays with a time column first:
    odom (t, x, y, z), ref (t, x, y, z), errors (t, e_x, e_y, e_z, |e_v|, e_att, e_yaw),
    motors (t, w0..w3); plan (N, 3) NED positions of the last plan; attitude (t, roll,
    pitch, yaw of q_ned_frd, the same of the desired q_ned_frd_des, omega_frd_radps xyz,
    the feed-forward omega_frd_des_radps xyz, the feed-forward thrust_des_n) at the matched
    steps [rad, rad/s, N]; thrust_cmd (t, T): the collective thrust [N] the commanded rotor
    speeds give (the vehicle's mixer, VehicleParams.wrench_from_rotor_speeds), None when
    the vehicle is inferred."""
    label: str
    odom: np.ndarray
    ref: np.ndarray
    errors: np.ndarray
    motors: np.ndarray
    plan: np.ndarray | None
    rotor_speed_max_radps: float
    rotor_speed_min_radps: float
    attitude: np.ndarray = field(default_factory=lambda: np.zeros((0, 14)))
    thrust_cmd: np.ndarray | None = None


@dataclass(frozen=True)
class ProvenanceReport:
    """What the recording says made it (quad_record.provenance): ``version`` of quad_flight
    and ``time`` base of the recorder (None: a recording from elsewhere); ``attachments``:
    the attached file names; ``nodes``: fully qualified node name -> {'parameters': the
    start-up values, 'vehicle_definition': the recorded vehicle (or None), 'changes':
    [{'t_s': sim time it is in force from, 'changed': {name: new value}}]}; ``skipped``:
    records that could not be read."""
    version: str | None
    time: str | None
    attachments: list
    nodes: dict
    skipped: list

    @classmethod
    def of(cls, prov) -> 'ProvenanceReport':
        nodes = {}
        for node in prov.nodes:
            h = prov.history(node)
            nodes[node] = {'parameters': dict(h[0].parameters),
                           'vehicle_definition': h[0].extra.get('vehicle_definition'),
                           'changes': [
                {'t_s': d.t_ns * 1e-9, 'changed': {k: d.parameters.get(k) for k in d.changed}}
                for d in h[1:]]}
        return cls(prov.recording.get('version'), prov.recording.get('time'),
                   [a.name for a in prov.attachments], nodes, list(prov.skipped))


@dataclass(frozen=True)
class AnalysisReport:
    """Everything ``analyze`` reports; :meth:`to_dict` gives the --json document.

    complete: False when ``problems`` is not empty (truncated recording, stack topics that
    could not be decoded): the numbers then cover only what was readable. ``warnings`` do
    not make a report partial (e.g. commands above the vehicle's max speed).
    log_time_is_wall: the MCAP log times are wall-clock times (else sim time).
    """
    recording: str
    namespace: str | None
    complete: bool
    problems: list
    warnings: list
    messages: int
    bytes: int
    log_time_is_wall: bool | None
    topics: dict
    tracking: TrackingReport | None
    motors: MotorReport | None
    ground: GroundReport | None
    timing: TimingReport
    vehicle: str
    series: FlightSeries | None = field(default=None, repr=False, compare=False)
    provenance: ProvenanceReport | None = None

    def to_dict(self) -> dict:
        d = {'schema': JSON_SCHEMA}
        for k in ('recording', 'namespace', 'complete', 'problems', 'warnings', 'messages', 'bytes',
                  'log_time_is_wall', 'vehicle'):
            d[k] = getattr(self, k)
        d['topics'] = {k: asdict(v) for k, v in self.topics.items()}
        for k in ('tracking', 'motors', 'ground', 'timing', 'provenance'):
            v = getattr(self, k)
            d[k] = None if v is None else asdict(v)
        return jsonable(d)


def coverage_warnings(tm: TimingReport) -> list:
    """What a recording of the states misses: its start (a flight starts at t = 0), and
    steps between its first and last state (issue 16)."""
    out = []
    if tm.first_state_s is not None and tm.state_period_s is not None \
            and tm.first_state_s >= tm.state_period_s:
        out.append(f'the recording starts at t = {tm.first_state_s:.3f} s (sim time): the '
                   f'first {tm.first_state_s:.3f} s of the flight are not in it (a recorder '
                   'started after the simulator had stepped?)')
    if tm.states_missing:
        out.append(f'{tm.states_missing} state(s) missing between t = {tm.first_state_s:.3f} '
                   f'and {tm.last_state_s:.3f} s (one every {tm.state_period_s:g} s expected)')
    return out


def jsonable(x):
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


class FlightAnalyzer:
    """Streaming analysis: feed RawMessage in (roughly) time order, then :meth:`report`.
    The namespace must be known before feeding (see :func:`choose_namespace`)."""

    ODOM_BATCH = 4096

    def _thrust_cmd(self, motors: np.ndarray) -> np.ndarray | None:
        """(t, collective thrust [N]) of the commanded rotor speeds rows (t, w0..w3)."""
        if self.vehicle is None or not len(motors):
            return None
        w = self.vehicle.wrench_from_rotor_speeds
        return np.column_stack([motors[:, 0], [w(r)[0] for r in motors[:, 1:5]]])

    def __init__(self, opts: AnalysisOptions, namespace: str, label: str = ''):
        self.opts = opts
        self.ns = namespace
        self.label = label
        if opts.vehicle == 'infer':
            w_min, w_max, src, infer = 0.0, 1.0, 'inferred', True
            self.vehicle = None
        else:
            from quad_core.vehicle import load_vehicle
            veh = load_vehicle(opts.vehicle)
            w_min, w_max, src, infer = (veh.rotor_speed_min_radps, veh.rotor_speed_max_radps,
                                        veh.name, False)
            self.vehicle = veh
        if opts.rotor_max_radps is not None or opts.rotor_min_radps is not None:
            w_max = opts.rotor_max_radps if opts.rotor_max_radps is not None else w_max
            w_min = opts.rotor_min_radps if opts.rotor_min_radps is not None else w_min
            src, infer = 'option', False
        self.vehicle_name = src if src in ('inferred', 'option') else opts.vehicle
        self.exact = MessageDecoder()
        self.fast = FastDecoder() if opts.fast_decode else None
        self.topics: dict[str, TopicMonitor] = {}
        self.tracking = TrackingMonitor(int(round(opts.match_tolerance_s * 1e9)), opts.series_cap)
        self.motors = MotorMonitor(w_min, w_max, opts.sat_tol, infer, opts.series_cap)
        self.motor_limits_source = src
        self.ground = GroundMonitor(opts.contact_height_m, opts.crash_speed_mps,
                                    math.radians(opts.crash_tilt_deg))
        self.timing = TimingMonitor()
        self.odom_path = Decimator(opts.series_cap)
        self._odom_b: list[tuple] = []
        self.plan: np.ndarray | None = None
        self._handlers: dict = {}
        self.undecodable: dict[str, str] = {}    # topic -> reason
        self.decode_errors: dict[str, int] = {}
        self.first_decode_error: dict[str, str] = {}
        self.fast_fallbacks = 0
        self.n = 0
        self.first_log_ns: int | None = None
        self.last_log_ns: int | None = None

    def _role(self, ch: ChannelInfo) -> str | None:
        ns, base = split_topic(ch.topic)
        role = None
        if base == 'clock' and ns in ('', self.ns):
            role = 'clock'
        elif ns == self.ns and base in ROLE_TYPES:
            role = base
        if role is not None:
            want = ROLE_TYPES[role]
            why = None
            if ch.message_encoding != 'cdr':
                why = f"message encoding '{ch.message_encoding}' (expected cdr)"
            elif ch.schema_name != want:
                why = f"type '{ch.schema_name or '<none>'}' (expected {want})"
            else:
                try:
                    self.exact.cls(want)
                except RecordingError as e:
                    why = e.detail
            if why:
                self.undecodable[ch.topic] = why
                role = None
        return role

    def _decoder(self, method: str):
        """The decode function for a row method: FastDecoder's, falling back to the exact
        decoder for a message it does not understand."""
        exact = getattr(self.exact, method)
        if self.fast is None:
            return exact
        fast = getattr(self.fast, method)

        def dec(data):
            try:
                return fast(data)
            except (ValueError, struct.error, UnicodeDecodeError, IndexError):
                self.fast_fallbacks += 1   # unexpected layout: the exact decoder decides
                return exact(data)
        return dec

    def _handler(self, role: str):
        """A function handling one RawMessage of the role (decode + feed the monitors)."""
        if role == 'odom_ned':
            dec = self._decoder('odom_row')
            buf = self._odom_b
            add = self.tracking.add_odom

            timing = self.timing.add_odom

            def h(m):
                row = dec(m.data)
                buf.append(row)
                if len(buf) >= self.ODOM_BATCH:
                    self._flush_odom()
                add(row)
                timing(row[0], m.log_time_ns, m.publish_time_ns)
        elif role == 'motor_speeds':
            dec = self._decoder('motor_row')
            add = self.motors.add

            def h(m):
                add(dec(m.data))
        elif role == 'setpoint':
            dec = self._decoder('setpoint_points')
            add = self.tracking.add_setpoint

            def h(m):
                add(*dec(m.data))
        elif role == 'clock':
            dec = self._decoder('clock_ns')
            add = self.timing.add_clock

            def h(m):
                add(dec(m.data), m.log_time_ns, m.publish_time_ns)
        else:  # planned_path
            dec = self._decoder('plan_ned')

            def h(m):
                self.plan = dec(m.data)
        return h

    def feed(self, m: RawMessage):
        self.n += 1
        topic = m.channel.topic
        log = m.log_time_ns
        tm = self.topics.get(topic)
        if tm is None:
            tm = self.topics[topic] = TopicMonitor(m.channel)
            role = self._role(m.channel)
            self._handlers[topic] = None if role is None else self._handler(role)
            if self.first_log_ns is None:
                self.first_log_ns = log
        tm.add(log, len(m.data), m.data)
        self.last_log_ns = log
        h = self._handlers[topic]
        if h is None:
            return
        try:
            h(m)
        except (ValueError, TypeError, AttributeError, IndexError, RuntimeError, struct.error) as e:
            # rclpy raises RMWError (a RuntimeError) for bytes that do not deserialize
            n = self.decode_errors.get(topic, 0)
            self.decode_errors[topic] = n + 1
            if n == 0:
                self.first_decode_error[topic] = f'{type(e).__name__}: {e}'

    def _flush_odom(self):
        if not self._odom_b:
            return
        rows = list(self._odom_b)
        self._odom_b.clear()      # same list object: the odom handler holds it
        O = np.array(rows, dtype=float)
        t_ns = [r[0] for r in rows]
        self.ground.add_rows(O, t_ns)
        self.odom_path.add_batch(np.column_stack([O[:, 0] * 1e-9, O[:, 1:4]]))

    def report(self, recording: Recording, problems: list[str]) -> AnalysisReport:
        self._flush_odom()
        self.tracking.finish()
        self.motors.finish()
        self.ground.finish()
        problems = list(problems)
        for topic, why in sorted(self.undecodable.items()):
            problems.append(f'{topic}: not analysed: {why}')
        for topic, n in sorted(self.decode_errors.items()):
            problems.append(f'{topic}: {n} message(s) could not be decoded (first: '
                            f'{self.first_decode_error[topic]})')
        warnings = []
        topics = {}
        for name, tm in sorted(self.topics.items()):
            nom, gaps = tm.intervals.finish()
            n_times = tm.intervals.n + (tm.first_ns is not None)   # distinct times taken
            span = None if n_times < 2 else (tm.last_ns - tm.first_ns) * 1e-9
            topics[name] = TopicReport(
                tm.type, tm.count, tm.bytes, _s(tm.first_ns), _s(tm.last_ns),
                (n_times - 1) / span if span else None, nom,
                tm.intervals.max_gap_ns * 1e-9 if n_times >= 2 else None, gaps,
                'stamp' if tm.stamped else 'log', tm.duplicates, tm.out_of_order)
            if tm.unstamped:
                problems.append(f'{name}: {tm.unstamped} message(s) too short for their stamp')
        tr = self.tracking
        tracking = None
        if tr.timeline.latest_stamp_ns is not None:   # no setpoint at all: nothing to track
            tracking = TrackingReport(dict(tr.how), self.opts.match_tolerance_s,
                                      VectorErrorReport.of(tr.e_p), VectorErrorReport.of(tr.e_v),
                                      ScalarErrorReport.of(tr.e_att), ScalarErrorReport.of(tr.e_yaw))
        mm = self.motors
        motors = None
        if mm.n:
            if mm.infer:
                w_min, w_max, fmax, fmin, fany = mm.inferred()
            else:
                w_max, w_min = mm.w_max, mm.w_min
                fmax, fmin = (mm.at_max / mm.n).tolist(), (mm.at_min / mm.n).tolist()
                fany = mm.any_sat / mm.n
                if float(mm.obs_max.max()) > w_max * 1.001:
                    warnings.append(f'motor commands reach {float(mm.obs_max.max()):.0f} rad/s, '
                                    f'above the max {w_max:.0f} rad/s of vehicle '
                                    f"'{self.vehicle_name}': wrong --vehicle?")
            motors = MotorReport(mm.n, w_min, w_max, self.motor_limits_source, fmax, fmin, fany,
                                 mm.obs_max.tolist(), mm.obs_min.tolist(), (mm.s / mm.n).tolist())
        g = self.ground
        ground = None
        if g.started_on_ground is not None:
            ground = GroundReport(g.h, g.v_crash, g.tilt_crash, g.started_on_ground,
                                  g.n_touchdowns, g.n_crashes, g.ground_ns * 1e-9,
                                  g.min_z if math.isfinite(g.min_z) else None, list(g.events))
        timing = self.timing.report()
        warnings[:0] = coverage_warnings(timing)
        if recording.truncation is not None:
            problems.insert(0, recording.truncation.describe())
        if tracking is not None and tracking.matched['unmatched'] and not any(
                tracking.matched[k] for k in ('exact', 'interp', 'nearest')):
            warnings.append('no odometry stamp matched a setpoint time (within '
                            f'{self.opts.match_tolerance_s} s): try --match-tolerance')
        w_lim = (mm.w_max, mm.w_min) if not mm.infer or not mm.n else (
            float(mm.obs_max.max()), float(mm.obs_min.min()))
        series = FlightSeries(self.label or str(recording.path), self.odom_path.array(4),
                              tr.ref_path.array(4), tr.series.array(7), mm.series.array(5),
                              self.plan, w_lim[0], w_lim[1], tr.attitude.array(14),
                              self._thrust_cmd(mm.series.array(5)))
        wall = None if self.first_log_ns is None else self.first_log_ns > WALL_NS_MIN
        from quad_record.provenance import read_provenance
        prov = ProvenanceReport.of(read_provenance(recording.path))
        for why in prov.skipped:
            warnings.append(f'unreadable provenance record: {why}')
        return AnalysisReport(str(recording.path), self.ns, not problems, problems, warnings,
                              self.n, recording.total_bytes, wall, topics, tracking, motors,
                              ground, timing, self.vehicle_name, series, prov)


def _s(ns):
    return None if ns is None else ns * 1e-9


def analyze_recording(path, opts: AnalysisOptions = AnalysisOptions(), label: str = '',
                      on_message: Callable[[RawMessage], None] | None = None) -> AnalysisReport:
    """Analyse one recording in a single streaming pass. Raises RecordingError when nothing
    can be analysed; a truncated file gives a report with complete=False."""
    rec = Recording(path)
    channels = rec.scan_channels()
    if not channels:
        if rec.scan_truncation is not None:
            raise RecordingError('corrupt', path, f'truncated at byte {rec.scan_truncation.size}: '
                                 'nothing readable before the cut (no complete chunk/record)')
        raise RecordingError('empty', path, 'the recording holds no topic')
    ns = choose_namespace(channels, opts.namespace)
    an = FlightAnalyzer(opts, ns, label)
    prog = Progress(rec.total_bytes, 'analyze', opts.progress)
    try:
        for i, m in enumerate(rec.messages()):
            an.feed(m)
            if on_message is not None:
                on_message(m)
            if (i & 1023) == 0:
                prog.update(rec.bytes_read)
    finally:
        prog.close(rec.bytes_read)
    if rec.truncation is not None and an.n == 0:
        raise RecordingError('corrupt', path, f'truncated at byte {rec.truncation.size}: no '
                             'complete message before the cut')
    return an.report(rec, [])
