"""Compile every per-step kernel once (or load it from numba's on-disk cache), so that
the first node started after an install or a kernel edit does not spend seconds
compiling while its lockstep peers wait on it (the simulator's failsafe is 0.5 s of wall
time). ``python -m quad_mission.warm``: run by scripts/setup.sh, and once after
``colcon build`` on a ROS install; about a second when the cache is warm. Exit status 0
also without numba (nothing to compile)."""
from __future__ import annotations

import sys
import time


def main() -> int:
    t0 = time.monotonic()
    from quad_core.jit import JIT_ENABLED
    if not JIT_ENABLED:
        print('quad_mission.warm: numba off, nothing to compile', file=sys.stderr)
        return 0
    from quad_core.types import MotorCommand, VehicleState
    from quad_core.vehicle import load_vehicle
    from quad_control.se3 import SE3Controller            # typed kernels: compiled at import
    from quad_planner.flatness import flat_to_setpoint, flat_to_setpoints
    from quad_planner.trajectories import Circle
    from quad_sim.dynamics import BatchDynamics, QuadDynamics, state_to_array
    import numpy as np

    v = load_vehicle('crazyflie')
    w = v.hover_rotor_speed_radps
    traj = Circle([0.0, 0.0, -1.0], 1.0, speed_mps=1.0)
    samples = [traj.sample(0.002 * k) for k in range(4)]
    sps = [flat_to_setpoint(samples[0], v, drag) for drag in (False, True)]
    flat_to_setpoints(samples, v, True)
    state = VehicleState.at_rest((1.0, 0.0, -1.0), rotor_speeds_radps=(w,) * 4)
    dyn = QuadDynamics(v)
    cmd = SE3Controller(v, drag_aware=True).update(0.0, state, sps[1])
    dyn.specific_force_frd(state, cmd)
    state = dyn.step(state, cmd, 1e-3)
    dyn.simulate(state, MotorCommand(np.full(4, w)), 2e-3)
    BatchDynamics(v).step(np.stack([state_to_array(state)] * 2), np.full((2, 4), w), 1e-3)
    print(f'quad_mission.warm: compiled or loaded in {time.monotonic() - t0:.1f} s',
          file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
