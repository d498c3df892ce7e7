"""Issue 9, closed graph: nothing leaves the host by default, domains are isolated, no
unsafe deserialisation in the sources, replay publishes only what was recorded.

Localhost-only by default: every console script that starts ROS (dynamics_node,
planner_node, controller_node, recorder, replay, quad-flight and the nodes it starts) is
run with ROS_AUTOMATIC_DISCOVERY_RANGE *unset*. What rmw was given cannot be read from
/proc/<pid>/environ: the ROS wheels re-exec Python at interpreter start-up (a .pth
file), before main() sets the variable with os.environ (putenv does not change the
exec-time environment block). What can be observed is the participant itself: with
SUBNET Fast DDS binds the SPDP multicast discovery port 7400 + 250 * domain (DDS-RTPS
9.6.1.1); with LOCALHOST it does not (it announces to localhost unicast peers only). The
test checks the sockets of each process (/proc/<pid>/fd + /proc/<pid>/net/udp), with a
SUBNET run of dynamics_node as the positive control of the method. For quad-flight's
children the exec-time environment is checked too (it sets the variable before it
starts them). (A SUBNET participant on the same host does discover a LOCALHOST one,
through the localhost unicast ports, so "can it be seen" does not tell the two apart.)

Runtime: ~25 s (the processes start in parallel).
"""
from __future__ import annotations

import ast
import signal
import time
from pathlib import Path

import pytest

from helpers_ros import (ROOT, Probe, Proc, environ_of, exe, fastdds_multicast_discovery_port,
                         make_env, udp_ports)

from quad_record.synthetic import SyntheticFlight, write_synthetic_flight


def _domain_ports(pid: int, domain: int) -> set:
    lo = fastdds_multicast_discovery_port(domain)
    try:
        return {p for _, p in udp_ports(pid) if lo <= p < lo + 250}
    except (FileNotFoundError, ProcessLookupError):
        return set()


def _children(pid: int) -> list[int]:
    out = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out.append(int(d.name))
    return out


def _wait(cond, timeout_s, what):
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f'timed out after {timeout_s} s waiting for {what}')
        time.sleep(0.1)


@pytest.fixture(scope='module')
def recording(tmp_path_factory):
    p = tmp_path_factory.mktemp('closed') / 'small.mcap'
    write_synthetic_flight(p, SyntheticFlight(duration_s=0.5, rate_hz=50.0))
    return p


def _scripts(tmp: Path, rec: Path) -> dict:
    return {
        'dynamics_node': exe('dynamics_node'),
        'planner_node': exe('planner_node'),
        'controller_node': exe('controller_node'),
        'recorder': exe('recorder') + ['--ros-args', '-p', f'output:={tmp / "rec.mcap"}'],
        'replay': exe('replay') + [str(rec), '--loop', '--remap',
                                   '/quad1/odom_ned:=/remapped/odom_ned'],
        'quad-flight': exe('quad-flight') + ['--scenario', 'hover', '--duration', '600',
                                             '--no-figures', '--out-dir', str(tmp / 'runs'),
                                             '--name', 'closed'],
    }


@pytest.fixture(scope='module')
def unset_runs(tmp_path_factory, recording):
    """Every script started at once, each on its own domain, the variable unset; plus
    the SUBNET control. Yields {name: (Proc, domain)}; stops them all at the end."""
    tmp = tmp_path_factory.mktemp('unset')
    runs = {}
    try:
        for name, argv in _scripts(tmp, recording).items():
            env = make_env()
            env.pop('ROS_AUTOMATIC_DISCOVERY_RANGE')
            runs[name] = (Proc(name, argv, env, tmp), int(env['ROS_DOMAIN_ID']))
        env = make_env(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
        runs['control:SUBNET'] = (Proc('subnet', exe('dynamics_node'), env, tmp),
                                  int(env['ROS_DOMAIN_ID']))
        yield runs
    finally:
        for p, _ in runs.values():
            if p.alive():
                p.p.send_signal(signal.SIGINT)
        for p, _ in runs.values():
            try:
                p.p.wait(20)
            except Exception:  # noqa: BLE001
                p.p.kill()
                p.p.wait()


def _participant_up(proc, domain):
    """The process (or, for quad-flight, it and its children) holds sockets of the domain."""
    pids = [proc.pid] + _children(proc.pid)
    return any(_domain_ports(pid, domain) for pid in pids)


#: The nodes each run shows in its domain (quad-flight: its own and its children's).
NODES = {'dynamics_node': {'dynamics_node'}, 'planner_node': {'planner'},
         'controller_node': {'controller'}, 'recorder': {'recorder'}, 'replay': {'replay'},
         'quad-flight': {'quad_flight', 'dynamics_node', 'planner', 'controller', 'recorder'},
         'control:SUBNET': {'dynamics_node'}}


def _wait_discovered(proc, domain, nodes):
    """Positive marker that every participant of the run is complete: a probe in its
    domain discovers its nodes. A participant announces itself (SPDP) only once it is
    enabled, after its constructor created every receiving socket it will have, the
    multicast discovery one included (the SUBNET control checks this at the same
    marker), so the sockets read after this are final."""
    probe = Probe(make_env(domain), name='closed_probe')
    try:
        _wait(lambda: nodes <= probe.node_names() or not proc.alive(), 60,
              f'a probe to discover {sorted(nodes)}')
    finally:
        probe.close()


def test_subnet_control_binds_the_multicast_discovery_port(unset_runs):
    proc, domain = unset_runs['control:SUBNET']
    _wait(lambda: _participant_up(proc, domain) or not proc.alive(), 60, 'the participant')
    _wait_discovered(proc, domain, NODES['control:SUBNET'])
    assert proc.alive(), proc.tail()
    port = fastdds_multicast_discovery_port(domain)
    # bound by the time the participant is discovered: the marker the tests below rely on
    assert port in _domain_ports(proc.pid, domain), sorted(_domain_ports(proc.pid, domain))


SCRIPT_NAMES = ['dynamics_node', 'planner_node', 'controller_node', 'recorder', 'replay',
                'quad-flight']


@pytest.mark.parametrize('name', SCRIPT_NAMES)
def test_console_script_is_localhost_only_by_default(unset_runs, name, request):
    proc, domain = unset_runs[name]
    _wait(lambda: _participant_up(proc, domain) or not proc.alive(), 60,
          f'{name} to create its participant')
    assert proc.alive(), f'{name} exited:\n{proc.tail()}'
    pids = [proc.pid] + (_children(proc.pid) if name == 'quad-flight' else [])
    if name == 'quad-flight':
        _wait(lambda: len(_children(proc.pid)) >= 4, 60, "quad-flight's nodes")
        pids = [proc.pid] + _children(proc.pid)
        _wait(lambda: all(_domain_ports(p, domain) for p in pids), 60,
              "quad-flight's nodes' participants")
        for child in pids[1:]:
            env = environ_of(child)
            assert env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST', (child, env.get(
                'ROS_AUTOMATIC_DISCOVERY_RANGE'))
            assert env.get('ROS_DOMAIN_ID') == str(domain)
    port = fastdds_multicast_discovery_port(domain)
    # every participant complete (discovered), so its sockets are all there: a SUBNET one
    # would hold the multicast port by now, as the control does
    _wait_discovered(proc, domain, NODES[name])
    assert proc.alive(), f'{name} exited:\n{proc.tail()}'
    bound = {p: sorted(_domain_ports(p, domain)) for p in pids}
    assert all(port not in ports for ports in bound.values()), \
        f'{name}: multicast discovery port {port} bound ({bound})'


# ---------------------------------------------------------------------------
# domains
# ---------------------------------------------------------------------------

def test_runs_in_different_domains_never_see_each_other(tmp_path):
    """Two simulators (namespaces /a and /b) on two domains; a probe on each: each sees
    only its own simulator's node and topics, and a message published on a shared topic
    name reaches only the probe of the same domain."""
    from std_msgs.msg import String
    envs = {k: make_env() for k in 'ab'}
    assert envs['a']['ROS_DOMAIN_ID'] != envs['b']['ROS_DOMAIN_ID']
    procs, probes = {}, {}
    try:
        for k, env in envs.items():
            procs[k] = Proc(f'sim_{k}', exe('dynamics_node') + ['--ros-args', '-r',
                                                                f'__ns:=/{k}'], env, tmp_path)
            probes[k] = Probe(env, name=f'probe_{k}')
        got = {k: [] for k in 'ab'}
        for k, pr in probes.items():
            pr.node.create_subscription(String, '/shared', lambda m, k=k: got[k].append(m.data),
                                        1000)
        pubs = {k: pr.node.create_publisher(String, '/shared', 10) for k, pr in probes.items()}
        seen = {k: set() for k in 'ab'}

        def observe():
            for k, pr in probes.items():
                seen[k] |= {n for n, _ in pr.node.get_topic_names_and_types()}
                seen[k] |= {f'{ns.rstrip("/")}/{n}'
                            for n, ns in pr.node.get_node_names_and_namespaces()}
            return all(f'/{k}/odom_ned' in seen[k] and f'/{k}/dynamics_node' in seen[k]
                       for k in 'ab')
        # Marker for discovery: each probe sees its own simulator, which is as old as the
        # other domain's one, so a leak of the other would have shown as well.
        _wait(observe, 60, 'each probe to see its own simulator')
        # Messages: both probes publish on /shared, round after round. Marker: each probe
        # has received rounds of its own domain sent after both its publisher and the
        # other domain's (created together) were delivering, so a message of the other
        # domain, were it matched, would have come too.
        def own(k):                  # the rounds probe k received from its own domain
            return [int(m[1:]) for m in list(got[k]) if m[0] == k]
        rounds = 20
        end = time.monotonic() + 60
        i = 0
        while not (own('a') and own('b')) or any(
                own(k)[-1] < max(own('a')[0], own('b')[0]) + rounds for k in 'ab'):
            for k in 'ab':
                pubs[k].publish(String(data=f'{k}{i}'))
            i += 1
            observe()
            time.sleep(0.05)
            assert time.monotonic() < end, 'no /shared message within a domain'
        for k, other in (('a', 'b'), ('b', 'a')):
            leaked = sorted(x for x in seen[k] if x.startswith(f'/{other}/'))
            assert not leaked, f'domain {k} saw {leaked}'
            assert {m[0] for m in got[k]} == {k}, f'probe {k} received {sorted(got[k])[:5]}'
        for p in procs.values():
            assert p.stop() == 0, p.tail()
    finally:
        for pr in probes.values():
            pr.close()
        for p in procs.values():
            if p.alive():
                p.p.kill()
                p.p.wait()


# ---------------------------------------------------------------------------
# no eval / exec / pickle / unsafe YAML in the sources
# ---------------------------------------------------------------------------

_SAFE_LOADERS = {'SafeLoader', 'CSafeLoader', 'BaseLoader', 'CBaseLoader'}
_BANNED_MODULES = {'pickle', 'cPickle', '_pickle', 'marshal', 'shelve', 'dill', 'cloudpickle',
                   'jsonpickle'}


def unsafe_calls(source: str, filename: str = '<src>') -> list[str]:
    """Lines using eval / exec / compile, pickle-like modules, or YAML loading that can
    build arbitrary Python objects (yaml.load / load_all without a safe Loader,
    yaml.unsafe_load, yaml.full_load, yaml.UnsafeLoader / FullLoader)."""
    out = []
    tree = ast.parse(source, filename)
    for node in ast.walk(tree):
        where = f'{filename}:{getattr(node, "lineno", 0)}'
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) \
                else None
            owner = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                else None
            if isinstance(f, ast.Name) and name in ('eval', 'exec', 'compile', '__import__'):
                out.append(f'{where}: {name}()')
            elif owner == 'yaml' and name in ('unsafe_load', 'unsafe_load_all', 'full_load',
                                              'full_load_all'):
                out.append(f'{where}: yaml.{name}()')
            elif owner == 'yaml' and name in ('load', 'load_all'):
                loader = [k.value for k in node.keywords if k.arg == 'Loader']
                loader += node.args[1:2]
                ok = any((isinstance(x, ast.Attribute) and x.attr in _SAFE_LOADERS)
                         or (isinstance(x, ast.Name) and x.id in _SAFE_LOADERS) for x in loader)
                if not ok:
                    out.append(f'{where}: yaml.{name}() without a safe Loader')
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) \
                else [node.module or '']
            for m in mods:
                if m.split('.')[0] in _BANNED_MODULES:
                    out.append(f'{where}: import {m}')
        elif isinstance(node, ast.Attribute) and node.attr in ('UnsafeLoader', 'FullLoader',
                                                                'Loader', 'UnsafeConstructor'):
            if isinstance(node.value, ast.Name) and node.value.id == 'yaml':
                out.append(f'{where}: yaml.{node.attr}')
    return out


def _sources() -> list[Path]:
    files = []
    for d in ('quad_core', 'quad_sim', 'quad_planner', 'quad_control', 'quad_ros',
              'quad_record', 'quad_mission', 'launch', 'scripts', 'bench'):
        files += sorted((ROOT / d).rglob('*.py'))
    return files + [ROOT / 'setup.py']


def test_checker_finds_what_it_looks_for():
    bad = '\n'.join([
        'import pickle', 'from marshal import loads', 'import yaml',
        'x = eval("1")', 'exec("x = 1")', 'yaml.load(s)', 'yaml.load(s, Loader=yaml.Loader)',
        'yaml.load(s, yaml.FullLoader)', 'yaml.unsafe_load(s)', 'yaml.full_load(s)',
        'yaml.safe_load(s)', 'yaml.load(s, Loader=yaml.SafeLoader)', 'json.loads(s)'])
    found = unsafe_calls(bad)
    lines = sorted({int(x.split(':')[1]) for x in found})
    assert lines == [1, 2, 4, 5, 6, 7, 8, 9, 10], found


def test_no_eval_exec_pickle_or_unsafe_yaml_in_the_sources():
    files = _sources()
    assert len(files) > 20
    found = []
    for f in files:
        found += unsafe_calls(f.read_text(encoding='utf-8'), str(f.relative_to(ROOT)))
    assert not found, found


def test_no_shell_strings_in_subprocess_calls():
    """subprocess with shell=True would hand a string to /bin/sh."""
    found = []
    for f in _sources():
        tree = ast.parse(f.read_text(encoding='utf-8'))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and any(
                    k.arg == 'shell' and isinstance(k.value, ast.Constant) and k.value.value
                    for k in node.keywords):
                found.append(f'{f.relative_to(ROOT)}:{node.lineno}')
    assert not found, found


# ---------------------------------------------------------------------------
# replay publishes only the recording's topics
# ---------------------------------------------------------------------------

def test_replay_publishes_only_the_recorded_topics(unset_runs, recording):
    """The replay started above (--loop, one remap): its publishers are exactly the
    recording's topics after remapping (which include /clock), besides rclpy's own
    /rosout and /parameter_events."""
    from quad_record.reader import Recording
    proc, domain = unset_runs['replay']
    recorded = set(Recording(recording).scan_channels())
    want = {('/remapped/odom_ned' if t == '/quad1/odom_ned' else t) for t in recorded}
    assert '/clock' in want and '/remapped/odom_ned' in want
    env = make_env(domain)
    probe = Probe(env, name='replay_probe')
    try:
        got = set()

        def pubs():
            nonlocal got
            try:
                got = {n for n, _ in probe.node.get_publisher_names_and_types_by_node(
                    'replay', '/')} - {'/rosout', '/parameter_events'}
            except Exception:  # noqa: BLE001 - node not discovered yet
                return False
            return want <= got
        _wait(pubs, 60, f'the replay publishers {sorted(want)}')
        assert got == want, f'extra {sorted(got - want)}, missing {sorted(want - got)}'
        topics = {n for n, _ in probe.node.get_topic_names_and_types()}
        assert '/quad1/odom_ned' not in topics, 'the remapped name must not be published'
    finally:
        probe.close()
