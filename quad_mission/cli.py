"""``quad-flight``: fly one scenario with one command and analyse the recording.

Usage::

    quad-flight                               # default scenario (takeoff_land), lockstep
    quad-flight --scenario figure8 --duration 20 --vehicle x500
    quad-flight --scenario circle --realtime --name my-circle
    quad-flight --vehicles 2 --scenario figure8
    quad-flight --rerun runs/a.mcap --set controller.kp_pos=[40,40,48]   # fly it again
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
   recorder subscribed to every topic, the simulator's included:
   :func:`quad_mission.gate.stack_ready`) this command unpauses it through its
   set_parameters service (:func:`quad_mission.gate.open_gate`), so the recording is
   complete from t=0.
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
import signal
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import yaml

from quad_mission.gate import MONITOR_CLOCK_TOPICS, STARTUP_TIMEOUT_S, Monitor, open_gate
from quad_mission.plan import REALTIME_CONTROL_RATE_HZ, NodeSpec, plan_nodes, plan_vehicles
from quad_mission.progress import Progress
from quad_mission.scenarios import (CLI_NODE, DEFAULT_SCENARIO, PROG, Scenario, UserError,
                                    list_scenarios, load_scenario)
from quad_mission.supervise import (Child, _executable, _failed_block, _startup_mistake,
                                    _stop_groups, hold_lockstep, stop_children)

__all__ = ['main', 'build_parser', 'parse_args', 'RunConfig', 'run']

#: --set aliases -> role.
_ROLE_ALIASES = {'sim': 'sim', 'dynamics': 'sim', 'dynamics_node': 'sim', 'planner': 'planner',
                 'planner_node': 'planner', 'controller': 'controller',
                 'controller_node': 'controller', 'recorder': 'recorder'}

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

STALL_TIMEOUT_S = 30.0       # /clock not advancing






def _prog() -> str:
    return PROG


# ---------------------------------------------------------------------------
# scenarios
# ---------------------------------------------------------------------------















# ---------------------------------------------------------------------------
# the node plan
# ---------------------------------------------------------------------------















# ---------------------------------------------------------------------------
# processes
# ---------------------------------------------------------------------------













# ---------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------

@dataclass
class _Interrupt:
    count: int = 0

    def __call__(self, signum, frame):
        self.count += 1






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
    p.add_argument('--scenario', default=None,
                   help=f'scenario name or params file (default {DEFAULT_SCENARIO}; '
                        'see --list-scenarios)')
    p.add_argument('--vehicle', default=None,
                   help='built-in vehicle (crazyflie, x500; default crazyflie) or vehicle '
                        'YAML file')
    p.add_argument('--rerun', metavar='RECORDING',
                   help="fly a recorded flight again: its scenario, vehicle, duration and "
                        "nodes' parameters from the recording (quad_mission.rerun); "
                        "--set and --duration change it")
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
    sets = _parse_set(a.set)          # a mistake here is found before anything is written
    rerun = None
    if a.rerun is not None:
        from quad_mission.rerun import plan_rerun
        if a.scenario is not None or a.vehicle is not None or a.vehicles != 1:
            raise UserError('--rerun takes the scenario and vehicle from the recording: '
                            'no --scenario, --vehicle or --vehicles with it')
        rerun = plan_rerun(a.rerun)
    sc = load_scenario(a.scenario or DEFAULT_SCENARIO) if rerun is None else None
    from quad_core.vehicle import VehicleConfigError, load_vehicle
    vehicle_arg = a.vehicle or 'crazyflie'
    if rerun is not None:
        out_dir = Path(a.out_dir)
        if out_dir.exists() and not out_dir.is_dir():
            raise UserError(f'--out-dir {out_dir}: exists and is not a directory')
        name, mcap, run_dir = _output_paths(
            out_dir, a.name or f'{rerun.scenario_name}-rerun-{_utc_stamp()}',
            rerun.scenario_name, a.overwrite)
        if mcap is not None and mcap.resolve() == rerun.source.resolve():
            raise UserError('--rerun: the new recording would replace the one flown again; '
                            'choose another --name')
        files = run_dir / 'rerun'
        files.mkdir(parents=True, exist_ok=True)
        (files / f'{rerun.scenario_name}.yaml').write_bytes(rerun.scenario_text)
        (files / 'vehicle.yaml').write_text(rerun.vehicle_text)
        sc = load_scenario(str(files / f'{rerun.scenario_name}.yaml'))
        vehicle_arg = str((files / 'vehicle.yaml').resolve())
    try:
        load_vehicle(vehicle_arg)
    except VehicleConfigError as e:
        raise UserError(f'--vehicle: {e}') from None
    if Path(vehicle_arg).suffix or os.sep in vehicle_arg:
        vehicle_arg = str(Path(vehicle_arg).resolve())
    dur = (sc.duration_s if rerun is None else rerun.duration_s) if a.duration is None \
        else a.duration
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
    extra = sets
    if rerun is not None:     # the recorded parameters, --set on top
        extra = {role: {**rerun.extra.get(role, {}), **sets.get(role, {})}
                 for role in set(rerun.extra) | set(sets)}
    out_dir = Path(a.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f'--out-dir {out_dir}: exists and is not a directory')
    if rerun is not None:
        pass                  # output paths chosen above (the files live in the run dir)
    elif a.record:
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


def run(cfg: RunConfig) -> int:
    """Fly ``cfg`` (processes, progress, shutdown), then analyse. Returns the exit status."""
    from quad_ros.common import default_ros_environment
    default_ros_environment()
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
