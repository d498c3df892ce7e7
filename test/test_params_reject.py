"""Issue 9, parameters: every parameter of every node rejects out-of-range values with a
reason, at start-up (one clear line on stderr, non-zero exit) and at run time
(set_parameters refused with a reason, old value kept); a malformed vehicle or waypoint
YAML gives one clear line naming the file and the key.

How the parameters are enumerated: each node (dynamics_node, planner, controller,
recorder) is constructed in this process with its defaults and asked for its declared
parameters and their ParameterDescriptors (the same thing /list_parameters and
/describe_parameters serve; test_services_enumerate_and_refuse checks that the running
executables serve exactly that). Bad values are derived from each descriptor, not
hand-picked per parameter:

* floating_point_range / integer_range: just above the upper and below the lower bound
  (when the bound is not the type's limit), and NaN for floats;
* 'one of: ...' in additional_constraints: a value that is not a choice;
* arrays: NaN entries, and one entry more than the default has;
* every parameter: a value of the wrong type;
* parameters whose constraint is not in the descriptor (file names, recorder settings):
  the semantic bad values of SEMANTIC below.

Start-up runs the node's console entry point (``main(argv)``) once per bad value, all
values of one node in one worker process (~0.05 s per value instead of ~2 s per
process; and no rclpy state shared with this process); a value that is accepted would
make the node spin, so a watchdog stops it after ACCEPT_WAIT_S and the case counts as
accepted. Runtime: ~20 s.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from helpers_ros import World, exe, make_env, ros_value

#: A value the node accepted leaves it spinning: stopped (and counted as accepted) after
#: this long. A rejection takes ~0.05 s; 10 s leaves a loaded machine room (it costs only
#: a case that fails anyway).
ACCEPT_WAIT_S = 10.0
#: A case running this long has hung: the worker prints its stacks and exits (a loaded
#: CI run once stopped at case 62 of the simulator's, its cause not shown).
CASE_LIMIT_S = 60.0
#: Declared by rclpy itself on every node, not by quad_flight.
RCLPY_PARAMS = {'use_sim_time', 'start_type_description_service'}

_ARRAYS = {ParameterType.PARAMETER_DOUBLE_ARRAY, ParameterType.PARAMETER_INTEGER_ARRAY,
           ParameterType.PARAMETER_STRING_ARRAY, ParameterType.PARAMETER_BOOL_ARRAY}
_NUMERIC = {ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER}


@dataclass(frozen=True)
class NodeKind:
    key: str            # pytest id
    prog: str           # console script (first word of its error line)
    node_name: str

    @property
    def module(self) -> str:
        return {'sim': 'quad_sim.node', 'planner': 'quad_planner.node',
                'controller': 'quad_control.node',
                'recorder': 'quad_record.recorder_node'}[self.key]

    def construct(self, context, overrides=()):
        kw = dict(context=context, parameter_overrides=list(overrides))
        if self.key == 'sim':
            from quad_sim.node import DynamicsNode
            return DynamicsNode(**kw)
        if self.key == 'planner':
            from quad_planner.node import PlannerNode
            return PlannerNode(**kw)
        if self.key == 'controller':
            from quad_control.node import ControllerNode
            return ControllerNode(**kw)
        from quad_record.recorder_node import RecorderNode
        return RecorderNode(**kw)


KINDS = [NodeKind('sim', 'dynamics_node', 'dynamics_node'),
         NodeKind('planner', 'planner_node', 'planner'),
         NodeKind('controller', 'controller_node', 'controller'),
         NodeKind('recorder', 'recorder', 'recorder')]
KIND_IDS = [k.key for k in KINDS]

#: Bad values the descriptors cannot express: (node, parameter) -> [(label, value)].
#: '{dir}' is replaced by an existing directory named *.mcap (the recorder appends '.mcap'
#: to other names, so a plain directory name is a valid output).
SEMANTIC = {
    ('sim', 'vehicle'): [('no such vehicle', 'no_such_vehicle')],
    ('planner', 'vehicle'): [('no such vehicle', 'no_such_vehicle')],
    ('controller', 'vehicle'): [('no such vehicle', 'no_such_vehicle')],
    ('planner', 'waypoint_yaws_rad'): [('one yaw for 4 waypoints', [0.5])],
    ('planner', 'segment_times_s'): [('two durations for 4 waypoints', [1.0, 2.0]),
                                     ('a zero duration', [1.0, 0.0, 1.0, 1.0])],
    ('recorder', 'output'): [('a directory', '{dir}')],
    ('recorder', 'compression'): [('unknown compression', 'gzip')],
    ('recorder', 'executor'): [('unknown executor', 'threads')],
    ('recorder', 'flush_period_s'): [('negative', -1.0), ('zero', 0.0), ('> 60 s', 61.0)],
    ('recorder', 'discovery_period_s'): [('zero', 0.0), ('> 60 s', 61.0)],
    ('recorder', 'qos_depth'): [('zero', 0)],
    ('recorder', 'chunk_size_bytes'): [('zero', 0)],
    ('recorder', 'max_prestart_messages'): [('negative', -1)],
    ('recorder', 'max_duration_s'): [('negative', -1.0), ('NaN', math.nan)],
    ('recorder', 'topics'): [('invalid topic name', ['not a topic!'])],
    ('recorder', 'exclude_topics'): [('invalid topic name', ['not a topic!'])],
}


# ---------------------------------------------------------------------------
# enumeration
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Declared:
    name: str
    type: int
    value: object
    read_only: bool
    fp_range: tuple | None
    int_range: tuple | None
    choices: tuple | None
    description: str


def _choices(text: str):
    m = re.search(r'one of: ([^;]*)', text or '')
    return tuple(c.strip() for c in m.group(1).split(',')) if m else None


def declared_parameters(node) -> dict[str, Declared]:
    names = [n for n in node._parameters if n not in RCLPY_PARAMS
             and not n.startswith('qos_overrides.')]
    out = {}
    for name, d in zip(names, node.describe_parameters(names)):
        p = node._parameters[name]          # get_parameter raises for a declared-by-type one
        unset = p.type_ == Parameter.Type.NOT_SET
        fr = d.floating_point_range[0] if d.floating_point_range else None
        ir = d.integer_range[0] if d.integer_range else None
        out[name] = Declared(
            name, int(d.type if unset else p.type_.value), [] if unset else p.value,
            bool(d.read_only),
            (fr.from_value, fr.to_value) if fr else None,
            (ir.from_value, ir.to_value) if ir else None,
            _choices(d.additional_constraints), d.description)
    return out


@pytest.fixture(scope='module')
def declared(tmp_path_factory):
    """{node key: {parameter: Declared}} from in-process nodes built with defaults."""
    tmp = tmp_path_factory.mktemp('params')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(make_env()['ROS_DOMAIN_ID']))
    out = {}
    try:
        for k in KINDS:
            over = ([Parameter('output', value=str(tmp / 'enum.mcap'))]
                    if k.key == 'recorder' else [])
            node = k.construct(ctx, over)
            try:
                out[k.key] = declared_parameters(node)
            finally:
                if k.key == 'recorder':
                    node.finish()
                node.destroy_node()
    finally:
        ctx.try_shutdown()
    return out


def _wrong_type(d: Declared):
    if d.type == ParameterType.PARAMETER_STRING:
        return 12345
    if d.type == ParameterType.PARAMETER_STRING_ARRAY:
        return [1.5, 2.5]
    return 'not_a_number'


def bad_values(kind: str, d: Declared, tmpdir: Path) -> list[tuple[str, object]]:
    """(label, value) pairs every one of which the node must refuse."""
    out = [('wrong type', _wrong_type(d))]
    if d.fp_range is not None:
        lo, hi = d.fp_range
        if math.isfinite(hi):
            out.append((f'above {hi:g}', hi + max(1.0, abs(hi))))
        if math.isfinite(lo):
            out.append((f'below {lo:g}', lo - max(1.0, abs(lo))))
        out.append(('NaN', math.nan))
    if d.int_range is not None:
        lo, hi = d.int_range
        if hi < 2 ** 63 - 1:
            out.append((f'above {hi}', hi + 1))
        if lo > -2 ** 63:
            out.append((f'below {lo}', lo - 1))
    if d.choices is not None:
        out.append(('not a choice', 'not_a_choice'))
    if d.type == ParameterType.PARAMETER_DOUBLE_ARRAY and d.value:
        out.append(('NaN entries', [math.nan] * len(d.value)))
        out.append((f'{len(d.value) + 1} entries', [float(d.value[0])] * (len(d.value) + 1)))
    for label, v in SEMANTIC.get((kind, d.name), []):
        if v == '{dir}':
            v = tmpdir / 'a_directory.mcap'
            v.mkdir(exist_ok=True)
            v = str(v)
        out.append((label, v))
    return out


def changed_valid_value(d: Declared):
    """A valid value different from the current one (for read-only checks)."""
    v = d.value
    if d.choices is not None:
        return next(c for c in d.choices if c != v)
    if d.type == ParameterType.PARAMETER_BOOL:
        return not v
    if d.type in _NUMERIC:
        r = d.fp_range or d.int_range
        if r is not None and math.isfinite(r[0]) and math.isfinite(r[1]) and r[0] != v:
            return type(v)((r[0] + v) / 2) if d.type == ParameterType.PARAMETER_DOUBLE \
                else int(r[0])
        return v + 1
    if d.type == ParameterType.PARAMETER_STRING:
        return 'x500' if v == 'crazyflie' else v + 'x/'
    if d.type in _ARRAYS and v:
        return [type(v[0])(v[0] + 1)] + list(v[1:])
    return v


# ---------------------------------------------------------------------------
# start-up: one line, non-zero exit
# ---------------------------------------------------------------------------

#: Runs a batch of console-script mains in one fresh process (stdin: JSON list of
#: {module, prog, args}); prints 'RESULT <json>' per case: the exit status (or
#: 'accepted' / 'raised ...') and everything written to fd 2 meanwhile. A node that
#: accepted the value is stopped after ACCEPT_WAIT_S by the SIGINT its runner handles
#: (quad_ros.common.StopRequest), or by shutting its context down.
_WORKER = r"""
import faulthandler, importlib, json, os, signal, sys, tempfile, threading
import rclpy
wait_s, case_limit_s = float(sys.argv[1]), float(sys.argv[2])
# a case that hangs prints every thread's stack to the worker's own stderr and ends it
hang_out = os.fdopen(os.dup(2), 'w')
for case in json.load(sys.stdin):
    main = importlib.import_module(case['module']).main
    accepted = []
    done = threading.Event()
    def stop():
        while not done.wait(wait_s):
            accepted.append(1)
            if signal.getsignal(signal.SIGINT) not in (signal.default_int_handler,
                                                      signal.SIG_DFL, signal.SIG_IGN):
                os.kill(os.getpid(), signal.SIGINT)
            else:
                rclpy.try_shutdown()
    t = threading.Thread(target=stop, daemon=True)
    err_file = tempfile.TemporaryFile()
    sys.stderr.flush()
    saved = os.dup(2)
    os.dup2(err_file.fileno(), 2)
    t.start()
    faulthandler.dump_traceback_later(case_limit_s, exit=True, file=hang_out)
    try:
        rc = main([case['prog'], *case['args']])
    except BaseException as e:
        rc = f'raised {type(e).__name__}: {e}'
    finally:
        faulthandler.cancel_dump_traceback_later()
        done.set()
        t.join()
        rclpy.try_shutdown()
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
    err_file.seek(0)
    err = err_file.read().decode(errors='replace')
    print('RESULT ' + json.dumps({'rc': 'accepted' if accepted else rc, 'err': err}),
          flush=True)
"""


def run_mains(cases: list[tuple[NodeKind, list[str]]], timeout_s: float = 480.0) -> list:
    """Each (node kind, ROS arguments) through the node's console entry point main(argv),
    all in one fresh Python process (no rclpy state shared with this one, and a hang
    there fails this test instead of the whole run). Returns [(status, stderr text)],
    status an int, 'accepted' or 'raised <exception>'."""
    import json
    import subprocess
    import sys
    payload = json.dumps([{'module': k.module, 'prog': k.prog, 'args': list(map(str, a))}
                          for k, a in cases])
    try:
        r = subprocess.run([sys.executable, '-c', _WORKER, str(ACCEPT_WAIT_S),
                            str(CASE_LIMIT_S)], input=payload, capture_output=True, text=True,
                           env=make_env(), timeout=timeout_s)
        out, err, how = r.stdout, r.stderr, f'exit status {r.returncode}'
    except subprocess.TimeoutExpired as e:
        def text(b):
            return b.decode(errors='replace') if isinstance(b, bytes) else (b or '')
        out, err, how = text(e.stdout), text(e.stderr), f'still running after {timeout_s:g} s'
    results = [json.loads(ln[7:]) for ln in out.splitlines() if ln.startswith('RESULT ')]
    if len(results) < len(cases):
        k, a = cases[len(results)]
        pytest.fail(f'the worker stopped ({how}) at case {len(results)} of {len(cases)}: '
                    f'{k.prog} {" ".join(map(str, a))}; its stderr (stacks if the case hung '
                    f'{CASE_LIMIT_S:g} s):\n{err[-6000:]}')
    return [(x['rc'], x['err']) for x in results]


def _startup_problem(kind: NodeKind, name: str, value, rc, err: str) -> str | None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if rc == 'accepted':
        return 'accepted (the node started)'
    if isinstance(rc, str):
        return rc
    if rc == 0:
        return 'exit status 0'
    if len(lines) != 1:
        return f'{len(lines)} stderr lines: {lines[:4]}'
    if not lines[0].startswith(f'{kind.prog}:'):
        return f'line does not start with {kind.prog!r}: {lines[0]!r}'
    if name not in lines[0] and not (isinstance(value, str) and value in lines[0]):
        return f'line names neither the parameter nor the value: {lines[0]!r}'
    return None


@pytest.mark.parametrize('kind', KINDS, ids=KIND_IDS)
def test_startup_rejects_every_bad_value(kind, declared, tmp_path):
    cases, what = [], []
    for name, d in declared[kind.key].items():
        for label, value in bad_values(kind.key, d, tmp_path):
            args = ['--ros-args', '-p', f'{name}:={ros_value(value)}']
            if kind.key == 'recorder' and name != 'output':
                args += ['-p', f'output:={tmp_path / f"r{len(cases)}.mcap"}']
            cases.append((kind, args))
            what.append((name, label, value))
    problems = []
    for (name, label, value), (rc, err) in zip(what, run_mains(cases)):
        why = _startup_problem(kind, name, value, rc, err)
        if why:
            problems.append(f'{name} = {value!r} ({label}): {why}')
    n = len(cases)
    print(f'\n{kind.prog}: {n} bad start-up values over {len(declared[kind.key])} parameters, '
          f'{n - len(problems)} rejected with one line')
    assert not problems, f'{len(problems)} of {n} bad values not rejected cleanly:\n' \
        + '\n'.join(problems)


# ---------------------------------------------------------------------------
# run time: refused with a reason, old value kept
# ---------------------------------------------------------------------------

@pytest.fixture
def live(tmp_path):
    """Build a node in this process (own context) for set_parameters calls."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(make_env()['ROS_DOMAIN_ID']))
    made = []

    def build(kind: NodeKind):
        over = ([Parameter('output', value=str(tmp_path / 'live.mcap'))]
                if kind.key == 'recorder' else [])
        node = kind.construct(ctx, over)
        made.append((kind, node))
        return node
    yield build
    for kind, node in made:
        if kind.key == 'recorder':
            node.finish()
        node.destroy_node()
    ctx.try_shutdown()


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if hasattr(a, '__len__') and not isinstance(a, str):
        return list(a) == list(b)
    return a == b


def _current(node, name):
    p = node._parameters[name]        # get_parameter raises for a declared-by-type one
    return [] if p.type_ == Parameter.Type.NOT_SET else p.value


def _runtime_problem(node, name, value, before) -> str | None:
    try:
        res = node.set_parameters([Parameter(name, value=value)])[0]
    except Exception as e:  # noqa: BLE001 - set_parameters must report, never raise
        return f'set_parameters raised {type(e).__name__}: {e}'
    now = _current(node, name)
    if res.successful:
        return f'accepted (value now {now!r})'
    if not res.reason.strip():
        return 'refused without a reason'
    if not _same(now, before):
        return f'refused but the value changed to {now!r}'
    return None


@pytest.mark.parametrize('kind', KINDS, ids=KIND_IDS)
def test_runtime_refuses_every_bad_value_and_keeps_the_old_one(kind, declared, live, tmp_path):
    node = live(kind)
    problems, n = [], 0
    for name, d in declared[kind.key].items():
        before = _current(node, name)
        for label, value in bad_values(kind.key, d, tmp_path):
            n += 1
            why = _runtime_problem(node, name, value, before)
            if why:
                problems.append(f'{name} = {value!r} ({label}): {why}')
    print(f'\n{kind.prog}: {n} bad run-time values over {len(declared[kind.key])} parameters, '
          f'{n - len(problems)} refused with a reason')
    assert not problems, f'{len(problems)} of {n} bad values not refused:\n' + '\n'.join(problems)


#: An old name of a renamed parameter of each node, and the name that replaced it.
RENAMED = {'sim': ('failsafe_timeout', 'failsafe_timeout_s'),
           'planner': ('horizon_dt', 'horizon_dt_s'),
           'controller': ('setpoint_timeout', 'setpoint_timeout_s'),
           'recorder': ('flush_period', 'flush_period_s')}


@pytest.mark.parametrize('kind', KINDS, ids=KIND_IDS)
def test_an_unknown_parameter_is_named_with_the_closest_one(kind, tmp_path, capfd):
    """rclpy ignores an override of an undeclared parameter; the node says so, once, with
    the closest declared name (a typo, or a name from before the units were added)."""
    old, new = RENAMED[kind.key]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(make_env()['ROS_DOMAIN_ID']))
    try:
        over = [Parameter(old, value=0.25), Parameter('no_such_thing_at_all', value=1)]
        if kind.key == 'recorder':
            over.append(Parameter('output', value=str(tmp_path / 'x.mcap')))
        node = kind.construct(ctx, over)
        try:
            err = capfd.readouterr().err
        finally:
            if kind.key == 'recorder':
                node.finish()
            node.destroy_node()
    finally:
        ctx.try_shutdown()
    lines = [ln for ln in err.splitlines() if 'ignored parameter' in ln]
    assert len(lines) == 2, err[-2000:]
    hinted = [ln for ln in lines if f'ignored parameter {old!r}' in ln]
    assert hinted and f'did you mean {new!r}?' in hinted[0], lines
    other = [ln for ln in lines if "'no_such_thing_at_all'" in ln]
    assert other and 'did you mean' not in other[0], lines


@pytest.mark.parametrize('kind', KINDS, ids=KIND_IDS)
def test_read_only_parameters_refuse_valid_changes(kind, declared, live):
    node = live(kind)
    ro = [d for d in declared[kind.key].values() if d.read_only]
    assert ro, f'{kind.prog} declares no read-only parameter'
    problems = []
    for d in ro:
        why = _runtime_problem(node, d.name, changed_valid_value(d), _current(node, d.name))
        if why:
            problems.append(f'{d.name}: {why}')
    assert not problems, problems


@pytest.mark.parametrize('kind', KINDS, ids=KIND_IDS)
def test_numeric_parameters_declare_their_range(kind, declared):
    """describe_parameters must tell a user the allowed range of every number."""
    missing = [d.name for d in declared[kind.key].values()
               if d.type in _NUMERIC and d.fp_range is None and d.int_range is None]
    assert not missing, f'{kind.prog}: numeric parameters without a declared range: {missing}'


# ---------------------------------------------------------------------------
# the running executables: /list_parameters, /describe_parameters, /set_parameters
# ---------------------------------------------------------------------------

def test_services_enumerate_and_refuse(declared, tmp_path):
    """The four executables (subprocesses) serve the parameters enumerated in-process,
    with the same ranges, and refuse an out-of-range set_parameters with a reason,
    keeping the old value."""
    from rcl_interfaces.msg import Parameter as ParamMsg
    from rcl_interfaces.srv import (DescribeParameters, GetParameters, ListParameters,
                                    SetParameters)
    w = World(tmp_path)
    try:
        w.start('sim', exe('dynamics_node'))
        w.start('planner', exe('planner_node'))
        w.start('controller', exe('controller_node'))
        w.start('recorder', exe('recorder') + ['--ros-args', '-p',
                                               f'output:={tmp_path / "svc.mcap"}'])
        for k in KINDS:
            req = ListParameters.Request()
            names = set(w.probe.call(ListParameters, f'/{k.node_name}/list_parameters',
                              req).result.names)
            names = {n for n in names
                     if n not in RCLPY_PARAMS and not n.startswith('qos_overrides.')}
            assert names == set(declared[k.key]), (k.prog, names ^ set(declared[k.key]))
            req = DescribeParameters.Request(names=sorted(names))
            descs = w.probe.call(DescribeParameters, f'/{k.node_name}/describe_parameters',
                          req).descriptors
            for d in descs:
                want = declared[k.key][d.name]
                fr = d.floating_point_range[0] if d.floating_point_range else None
                assert ((fr.from_value, fr.to_value) if fr else None) == want.fp_range, d.name
                assert bool(d.read_only) == want.read_only, d.name
        # one refused change per node through the service
        cases = {'dynamics_node': ('real_time_factor', 1000.0),
                 'planner': ('v_max_mps', -1.0),
                 'controller': ('setpoint_timeout_s', -5.0)}
        for node_name, (pname, bad) in cases.items():
            pm = Parameter(pname, value=bad).to_parameter_msg()
            res = w.probe.call(SetParameters, f'/{node_name}/set_parameters',
                        SetParameters.Request(parameters=[ParamMsg(name=pm.name, value=pm.value)]))
            r = res.results[0]
            assert not r.successful and r.reason.strip(), (node_name, pname, r)
            got = w.probe.call(GetParameters, f'/{node_name}/get_parameters',
                        GetParameters.Request(names=[pname])).values[0]
            kind = next(k for k in KINDS if k.node_name == node_name)
            assert got.double_value == declared[kind.key][pname].value, (node_name, pname)
        codes = w.stop(['sim', 'planner', 'controller', 'recorder'])
        assert set(codes.values()) == {0}, {n: w.procs[n].tail() for n, c in codes.items() if c}
    finally:
        w.close()


# ---------------------------------------------------------------------------
# malformed vehicle and waypoint YAML
# ---------------------------------------------------------------------------

_GOOD_VEHICLE = """\
name: test_quad
mass: 0.03
inertia: [1.43e-5, 1.43e-5, 2.89e-5]
layout: x
arm_length: 0.043
k_f: 2.3e-8
k_m: 7.8e-10
motor_time_constant: 0.072
rotor_speed_min: 0.0
rotor_speed_max: 2500.0
"""

#: (case id, file text, key (or 'line N') the error must name).
VEHICLE_CASES = [
    ('yaml syntax', _GOOD_VEHICLE + 'k_d: [1.0, 2.0\n', 'line'),
    ('missing mass', _GOOD_VEHICLE.replace('mass: 0.03\n', ''), 'mass'),
    ('mass not a number', _GOOD_VEHICLE.replace('mass: 0.03', 'mass: heavy'), 'mass'),
    ('negative mass', _GOOD_VEHICLE.replace('mass: 0.03', 'mass: -0.03'), 'mass'),
    ('unknown key', _GOOD_VEHICLE + 'mass_kg: 0.03\n', 'mass_kg'),
    ('inertia shape', _GOOD_VEHICLE.replace('[1.43e-5, 1.43e-5, 2.89e-5]', '[1.0, 2.0]'),
     'inertia'),
    ('nan k_f', _GOOD_VEHICLE.replace('k_f: 2.3e-8', 'k_f: .nan'), 'k_f'),
    ('max below hover', _GOOD_VEHICLE.replace('rotor_speed_max: 2500.0', 'rotor_speed_max: 100.0'),
     'rotor_speed_max'),
    ('top level list', '- mass: 0.03\n', 'top level'),
]


@pytest.mark.parametrize('case,text,key', VEHICLE_CASES, ids=[c[0] for c in VEHICLE_CASES])
def test_malformed_vehicle_yaml_gives_one_line_with_file_and_key(case, text, key, tmp_path):
    from quad_core.vehicle import VehicleConfigError, load_vehicle
    f = tmp_path / 'bad_vehicle.yaml'
    f.write_text(text)
    with pytest.raises(VehicleConfigError) as ei:
        load_vehicle(str(f))
    msg = str(ei.value)
    assert '\n' not in msg and str(f) in msg and key in msg, msg


def test_nodes_report_a_malformed_vehicle_file_in_one_line(tmp_path):
    """What a user of each node sees for each file above: one line naming file and key."""
    cases, what = [], []
    for i, (case, text, key) in enumerate(VEHICLE_CASES):
        f = tmp_path / f'vehicle_{i}.yaml'
        f.write_text(text)
        for kind in KINDS[:3]:
            cases.append((kind, ['--ros-args', '-p', f'vehicle:={f}']))
            what.append((case, kind, f, key))
    problems = []
    for (case, kind, f, key), (rc, err) in zip(what, run_mains(cases)):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if not (rc == 2 and len(lines) == 1 and lines[0].startswith(f'{kind.prog}: error:')
                and str(f) in lines[0] and key in lines[0]):
            problems.append(f'{case} / {kind.prog}: status {rc}, {lines[:3]}')
    assert not problems, problems


def test_good_vehicle_file_is_accepted(tmp_path):
    """The cases above are the good file with one defect each."""
    from quad_core.vehicle import load_vehicle
    f = tmp_path / 'good.yaml'
    f.write_text(_GOOD_VEHICLE)
    assert load_vehicle(str(f)).mass_kg == pytest.approx(0.03)


def _params_file(tmp_path, body: str) -> Path:
    f = tmp_path / 'waypoints.yaml'
    f.write_text('/**/planner:\n  ros__parameters:\n    trajectory: waypoints\n' + body)
    return f


WAYPOINT_BODIES = {
    'syntax': '    waypoints_m: [1.0, 0.0, -1.0,\n',
    'length': '    waypoints_m: [1.0, 0.0]\n',                 # not a multiple of 3
    'nan': '    waypoints_m: [1.0, 0.0, .nan]\n',              # NaN
    'type': '    waypoints_m: "north"\n',                      # wrong type
}


@pytest.fixture(scope='module')
def waypoint_results(tmp_path_factory):
    """planner_node started with each malformed params file: {case: (file, status, lines)}."""
    tmp = tmp_path_factory.mktemp('waypoints_m')
    files = {}
    for case, body in WAYPOINT_BODIES.items():
        (tmp / case).mkdir()
        files[case] = _params_file(tmp / case, body)
    res = run_mains([(KINDS[1], ['--ros-args', '--params-file', str(f)])
                     for f in files.values()])
    return {case: (files[case], rc, [ln for ln in err.splitlines() if ln.strip()])
            for case, (rc, err) in zip(files, res)}


def test_waypoint_yaml_syntax_error_names_file_and_line(waypoint_results):
    f, rc, lines = waypoint_results['syntax']
    assert rc == 2 and len(lines) == 1, (rc, lines)
    assert str(f) in lines[0] and 'line' in lines[0], lines[0]


@pytest.mark.parametrize('case', ['length', 'nan', 'type'])
def test_malformed_waypoints_name_file_and_key(case, waypoint_results):
    f, rc, lines = waypoint_results[case]
    assert rc == 2 and len(lines) == 1, (rc, lines)
    assert 'waypoints_m' in lines[0], lines[0]
    assert str(f) in lines[0], lines[0]
