"""``quad-flight --rerun RECORDING``: fly a recorded flight again (issue 17).

What the recording carries (quad_record.provenance) decides the new flight: the attached
scenario file, the vehicle definition, the duration (the simulator's ``max_sim_time_s``)
and every start-up parameter of the simulator, the planner and the controller, including
the initial state and the noise and gust seeds. Those parameters are passed to the nodes
as overrides, ``--set`` goes on top of them. Lockstep is deterministic, so on unchanged
code the new recording's odometry is byte-identical to the old one, and ``analyze A
--compare B`` shows the closed-loop effect of a change (and lists the parameters that
differ).

Left to the new run: the output paths, ``paused`` and ``start_subscribers`` (the start
gate sets them), ``use_sim_time``, and empty lists, which a ``-p`` override cannot type.
A recording of several vehicles is refused (one line): their spacing and names are not
rebuilt yet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

__all__ = ['RerunPlan', 'plan_rerun', 'SKIPPED']

#: Recorded parameters the new run decides itself.
SKIPPED = frozenset({'use_sim_time', 'paused', 'start_subscribers', 'max_sim_time_s', 'vehicle',
                     'output', 'overwrite', 'attachments'})
_NODES = {'sim': 'dynamics_node', 'planner': 'planner', 'controller': 'controller'}


@dataclass(frozen=True)
class RerunPlan:
    """scenario_name / scenario_text: the attached scenario file; vehicle_text: the
    recorded vehicle definition as a vehicle YAML file; duration_s: the recorded flight's;
    extra: role -> {parameter: recorded start-up value} for sim, planner, controller."""
    source: Path
    scenario_name: str
    scenario_text: bytes
    vehicle_text: str
    duration_s: float
    extra: dict


def plan_rerun(path) -> RerunPlan:
    """What to fly again from recording ``path``. Raises UserError (one line) when the
    recording does not carry what a re-flight needs."""
    import yaml

    from quad_mission.scenarios import UserError
    from quad_record.provenance import read_provenance
    from quad_record.reader import RecordingError
    src = Path(path)
    try:
        prov = read_provenance(src)
    except RecordingError as e:
        raise UserError(f'--rerun: {e}') from None
    yamls = [a for a in prov.attachments if a.name.endswith(('.yaml', '.yml'))]
    if len(yamls) != 1:
        raise UserError(f'--rerun {src}: the recording carries {len(yamls)} scenario files '
                        '(a recording made by quad-flight carries one)')
    sim = prov.at('/dynamics_node')
    if sim is None:
        raise UserError(f'--rerun {src}: no recorded simulator parameters (nodes with records: '
                        f'{", ".join(prov.nodes) or "none"})')
    if sim.parameters.get('vehicles'):
        raise UserError(f'--rerun {src}: a recording of several vehicles cannot be flown '
                        'again yet')
    extra = {}
    for role, node in _NODES.items():
        doc = prov.at('/' + node)
        if doc is None:
            raise UserError(f'--rerun {src}: no recorded parameters of /{node}')
        extra[role] = {k: v for k, v in doc.parameters.items()
                       if k not in SKIPPED and v is not None and v != [] and v != ''}
    vdef = sim.extra.get('vehicle_definition')
    if not isinstance(vdef, dict):
        raise UserError(f'--rerun {src}: no recorded vehicle definition')
    dur = sim.parameters.get('max_sim_time_s')
    if not (isinstance(dur, (int, float)) and math.isfinite(dur) and dur > 0):
        raise UserError(f'--rerun {src}: the recorded flight has no duration '
                        '(max_sim_time_s); give --duration')
    return RerunPlan(src, Path(yamls[0].name).stem, yamls[0].data,
                     yaml.safe_dump(vdef, sort_keys=False), float(dur), extra)
