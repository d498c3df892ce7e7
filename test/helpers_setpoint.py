"""Setpoint comparisons and planner parameter values shared by the planner's tests (no
ROS import)."""
from __future__ import annotations

import numpy as np
import pytest

from quad_planner import planning

FLAT_VECTORS = ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4')
SP_VECTORS = ('q_ned_frd_des', 'omega_frd_des_radps', 'alpha_frd_des_radps2', 'torque_frd_nm')


def same_setpoint(a, b) -> bool:
    """Bit-identical setpoints (flat.t_s aside: on decode it is the offset from each
    message's own stamp)."""
    fa, fb = a.flat, b.flat
    return (all(np.array_equal(getattr(fa, n), getattr(fb, n)) for n in FLAT_VECTORS)
            and (fa.yaw_rad, fa.yaw_rate_radps, fa.yaw_acc_radps2)
            == (fb.yaw_rad, fb.yaw_rate_radps, fb.yaw_acc_radps2)
            and all(np.array_equal(getattr(a, n), getattr(b, n)) for n in SP_VECTORS)
            and a.thrust_n == b.thrust_n)


def assert_setpoint_equal(got, want, tol=1e-12):
    """Equal setpoints to a relative and absolute tolerance (quaternions up to sign)."""
    f, g = got.flat, want.flat
    for name in ('p_ned_m', 'v_ned_mps', 'a_ned_mps2', 'j_ned_mps3', 's_ned_mps4'):
        np.testing.assert_allclose(getattr(f, name), getattr(g, name), rtol=tol, atol=tol,
                                   err_msg=name)
    for name in ('yaw_rad', 'yaw_rate_radps', 'yaw_acc_radps2'):
        assert getattr(f, name) == pytest.approx(getattr(g, name), rel=tol, abs=tol), name
    assert abs(float(np.dot(got.q_ned_frd_des, want.q_ned_frd_des))) == pytest.approx(1.0, abs=tol)
    for name in ('omega_frd_des_radps', 'alpha_frd_des_radps2', 'torque_frd_nm'):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-9, atol=1e-12,
                                   err_msg=name)
    assert got.thrust_n == pytest.approx(want.thrust_n, rel=tol)



def planner_values(frame='ned', **kw) -> dict:
    """Every planner parameter at its default (in ``frame``), then ``kw``."""
    v = {k: planning.ned_default(k, frame) for k in planning.PARAMETERS}
    v['input_frame'] = frame
    v.update(kw)
    return v
