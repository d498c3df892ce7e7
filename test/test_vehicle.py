"""Vehicle parameters, mixer and YAML loading (quad_core.vehicle)."""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from quad_core.constants import GRAVITY_MPS2
from quad_core.vehicle import (VehicleConfigError, VehicleParams, load_vehicle, mixer_matrix,
                               plus_layout, vehicle_from_dict, vehicle_to_dict, x_layout)

speeds = st.lists(st.floats(0.0, 3000.0), min_size=4, max_size=4)


def _plus_vehicle(arm, beta, delta):
    pos, spin = plus_layout(arm)
    return VehicleParams(name='plus', mass_kg=0.5, inertia_frd_kg_m2=np.diag([1e-3, 1e-3, 2e-3]),
                         rotor_pos_frd_m=pos, rotor_spin=spin, k_f=beta, k_m=delta,
                         motor_tau_s=0.02, rotor_speed_min_radps=0.0,
                         rotor_speed_max_radps=1e6)


@given(speeds, st.floats(0.05, 1.0), st.floats(1e-8, 1e-5), st.floats(1e-10, 1e-6))
def test_plus_layout_matches_doc000(w, arm, beta, delta):
    """Doc 000, "Thrust force & torques - block (a)": T = beta sum w_i^2,
    tau_phi = l beta (w4^2 - w2^2), tau_theta = l beta (w3^2 - w1^2),
    tau_psi = delta (-w1^2 + w2^2 - w3^2 + w4^2).

    The slides write the thrust along +z (z up), so their body frame is FLU; the
    roll/pitch formulas then put rotor 1 front, 2 right, 3 rear, 4 left, and the
    yaw formula makes 1 and 3 (front/rear) the counter-clockwise rotors. In FRD:
    tau_x = tau_phi, tau_y = -tau_theta, tau_z = -tau_psi. plus_layout numbers
    rotor_0 front, rotor_1 rear, rotor_2 right, rotor_3 left.
    """
    w1, w2, w3, w4 = (x * x for x in (w[0], w[2], w[1], w[3]))   # doc numbering
    tau_phi = arm * beta * (-w2 + w4)
    tau_theta = arm * beta * (-w1 + w3)
    tau_psi = delta * (-w1 + w2 - w3 + w4)
    expected = [beta * (w1 + w2 + w3 + w4), tau_phi, -tau_theta, -tau_psi]
    got = _plus_vehicle(arm, beta, delta).wrench_from_rotor_speeds(w)
    scale = max(1e-30, max(abs(x) for x in expected))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * scale)


def test_x_layout_signs():
    """PX4 X numbering: more thrust on the right rotors rolls right-wing-up
    (negative FRD roll), on the front rotors pitches nose-up (positive), on the CCW
    rotors (0, 1) yaws nose-right (positive: their drag torque on the body is CCW
    seen from below)."""
    v = load_vehicle('crazyflie')
    base = np.full(4, 1500.0)
    T0 = v.wrench_from_rotor_speeds(base)
    np.testing.assert_allclose(T0[1:], 0.0, atol=1e-18)
    right, front, ccw = [0, 3], [0, 2], [0, 1]
    for idx, axis, sign in ((right, 1, -1), (front, 2, +1), (ccw, 3, +1)):
        w = base.copy()
        w[idx] += 100.0
        wr = v.wrench_from_rotor_speeds(w)
        assert np.sign(wr[axis]) == sign
        others = [a for a in (1, 2, 3) if a != axis]
        np.testing.assert_allclose(wr[others], 0.0, atol=1e-15)


X500 = load_vehicle('x500')


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
def test_mixer_inverse_round_trip(u):
    v = X500
    wrench = np.array([v.weight_n * (1 + u[0]), 0.5 * u[1], 0.5 * u[2], 0.05 * u[3]])
    w2 = v.rotor_speeds_sq_from_wrench(wrench)
    np.testing.assert_allclose(v.mixer @ w2, wrench, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('name', ['crazyflie', 'x500'])
def test_hover_speed_carries_weight(name):
    v = load_vehicle(name)
    w = np.full(4, v.hover_rotor_speed_radps)
    T, tx, ty, tz = v.wrench_from_rotor_speeds(w)
    assert T == pytest.approx(v.mass_kg * GRAVITY_MPS2, rel=1e-14)
    assert abs(tx) + abs(ty) + abs(tz) < 1e-12 * T
    assert v.hover_rotor_speed_radps < v.rotor_speed_max_radps


# RotorPy 3.0, rotorpy/vehicles/crazyflie_params.py (reference data, ENU/FLU frame).
ROTORPY_CF = dict(mass=0.03, Ixx=1.43e-5, Iyy=1.43e-5, Izz=2.89e-5, d=0.043,
                  k_eta=2.3e-08, k_m=7.8e-10, k_d=10.2506e-07, k_z=7.553e-07, k_h=0.0,
                  k_flap=0.0, tau_m=0.072, rotor_speed_min=0.0, rotor_speed_max=2500.0,
                  c_D=(0.0, 0.0, 0.0),
                  rotor_pos_flu=0.043 * np.array([[0.70710678118, 0.70710678118, 0],
                                                  [0.70710678118, -0.70710678118, 0],
                                                  [-0.70710678118, -0.70710678118, 0],
                                                  [-0.70710678118, 0.70710678118, 0]]),
                  rotor_directions=np.array([1, -1, 1, -1]))


def test_crazyflie_matches_rotorpy_parameters():
    v = load_vehicle('crazyflie')
    r = ROTORPY_CF
    assert v.mass_kg == r['mass']
    np.testing.assert_array_equal(np.diag(v.inertia_frd_kg_m2), [r['Ixx'], r['Iyy'], r['Izz']])
    assert np.count_nonzero(v.inertia_frd_kg_m2 - np.diag(np.diag(v.inertia_frd_kg_m2))) == 0
    assert (v.k_f, v.k_m, v.k_d, v.k_z) == (r['k_eta'], r['k_m'], r['k_d'], r['k_z'])
    assert v.motor_time_constants_s == (r['tau_m'], r['tau_m'])
    assert (v.rotor_speed_min_radps, v.rotor_speed_max_radps) == (r['rotor_speed_min'],
                                                                   r['rotor_speed_max'])
    np.testing.assert_array_equal(v.body_drag_frd, r['c_D'])
    # Terms this project leaves out are zero in RotorPy's Crazyflie set.
    assert r['k_h'] == 0.0 and r['k_flap'] == 0.0


def test_crazyflie_geometry_matches_rotorpy_wrench():
    """RotorPy's wrench (FLU): thrust k_eta w^2 along +z at r_i, yaw moment
    rotor_directions_i k_m w^2 about +z. Converted to FRD (y, z negated) it must
    equal our mixer's wrench, with the rotors matched by position."""
    v = load_vehicle('crazyflie')
    r = ROTORPY_CF
    flip = np.diag([1.0, -1.0, -1.0])
    pos_frd = r['rotor_pos_flu'] @ flip
    perm = [int(np.argmin(np.linalg.norm(pos_frd - p, axis=1))) for p in v.rotor_pos_frd_m]
    assert sorted(perm) == [0, 1, 2, 3]
    np.testing.assert_allclose(pos_frd[perm], v.rotor_pos_frd_m, atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(20):
        w_theirs = rng.uniform(0, 2500, 4)
        f = r['k_eta'] * w_theirs ** 2
        M = sum(np.cross(r['rotor_pos_flu'][j], [0, 0, f[j]]) for j in range(4))
        M = M + np.array([0, 0, np.sum(r['rotor_directions'] * r['k_m'] * w_theirs ** 2)])
        expected = np.concatenate([[f.sum()], flip @ M])
        got = v.wrench_from_rotor_speeds(w_theirs[perm])
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * f.sum())


def test_crazyflie_matches_installed_rotorpy():
    from rotorpy.vehicles.crazyflie_params import quad_params as rp   # test extra: never skipped
    v = load_vehicle('crazyflie')
    assert (v.mass_kg, v.k_f, v.k_m, v.k_d, v.k_z, v.motor_tau_s) == (
        rp['mass'], rp['k_eta'], rp['k_m'], rp['k_d'], rp['k_z'], rp['tau_m'])
    assert rp.get('k_flap', 0.0) == 0.0 and rp.get('k_h', 0.0) == 0.0


def test_x500_is_px4_gazebo_model():
    v = load_vehicle('x500')
    assert v.mass_kg == pytest.approx(2.0 + 4 * 0.016076923076923075, abs=1e-4)
    np.testing.assert_allclose(np.hypot(v.rotor_pos_frd_m[:, 0], v.rotor_pos_frd_m[:, 1]),
                               0.174 * math.sqrt(2.0))
    pos, spin = x_layout(0.174 * math.sqrt(2.0))
    np.testing.assert_allclose(v.rotor_pos_frd_m[:, :2], pos[:, :2], atol=1e-12)
    np.testing.assert_array_equal(v.rotor_spin, spin)
    assert v.k_m / v.k_f == pytest.approx(0.016)
    assert v.motor_time_constants_s == (0.0125, 0.025)
    assert 1.5 < v.max_thrust_n / v.weight_n < 2.0
    # Rotor z offset does not change the mixer (thrust is parallel to z).
    np.testing.assert_allclose(v.mixer, mixer_matrix(pos, spin, v.k_f, v.k_m), rtol=1e-12)


def test_caller_arrays_not_frozen():
    pos, spin = x_layout(0.1)
    v = VehicleParams(name='a', mass_kg=1.0, inertia_frd_kg_m2=np.eye(3) * 0.01,
                      rotor_pos_frd_m=pos, rotor_spin=spin, k_f=1e-5, k_m=1e-7,
                      motor_tau_s=0.02, rotor_speed_min_radps=0.0, rotor_speed_max_radps=2000.0)
    pos[0, 0] = 5.0      # the caller's array stays writable and is not shared
    assert v.rotor_pos_frd_m[0, 0] != 5.0
    with pytest.raises(ValueError):
        v.rotor_pos_frd_m[0, 0] = 1.0


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------

BAD_FIELDS = [
    (dict(mass_kg=0.0), 'mass_kg'), (dict(mass_kg=-1.0), 'mass_kg'),
    (dict(mass_kg=float('nan')), 'mass_kg'), (dict(k_f=0.0), 'k_f'), (dict(k_m=-1e-9), 'k_m'),
    (dict(motor_tau_s=0.0), 'motor_tau_s'), (dict(motor_tau_down_s=0.0), 'motor_tau_down_s'),
    (dict(inertia_frd_kg_m2=np.diag([1e-5, -1e-5, 1e-5])), 'inertia'),
    (dict(inertia_frd_kg_m2=np.array([[1e-5, 1e-6, 0], [0, 1e-5, 0], [0, 0, 1e-5]])), 'inertia'),
    (dict(inertia_frd_kg_m2=np.eye(2)), 'inertia'),
    (dict(rotor_spin=np.array([1.0, 1.0, 1.0, -1.0])), 'rotor_spin'),
    (dict(rotor_spin=np.array([1.0, 0.5, -1.0, -1.0])), 'rotor_spin'),
    (dict(rotor_pos_frd_m=np.zeros((4, 3))), 'rotor_positions'),
    (dict(rotor_pos_frd_m=np.zeros((3, 3))), 'rotor_positions'),
    (dict(rotor_speed_min_radps=3000.0), 'rotor_speed_min'),
    (dict(rotor_speed_max_radps=1000.0), 'rotor_speed_max'),
    (dict(k_d=-1.0), 'k_d'), (dict(body_drag_frd=np.array([0.0, -1.0, 0.0])), 'body_drag'),
]


@pytest.mark.parametrize('change,key', BAD_FIELDS)
def test_bad_values_raise_one_clear_error(change, key):
    v = load_vehicle('crazyflie')
    with pytest.raises(VehicleConfigError) as e:
        dataclasses.replace(v, **change)
    assert key in str(e.value)
    assert str(e.value).count('\n') == 0


def _yaml_dict():
    return dict(name='t', mass=1.0, inertia=[0.01, 0.01, 0.02], layout='x', arm_length=0.2,
                k_f=1e-5, k_m=1e-7, motor_time_constant=0.02, rotor_speed_max=2000.0)


def test_vehicle_from_dict_ok_and_optional_keys():
    d = _yaml_dict()
    v = vehicle_from_dict(d)
    assert v.motor_tau_down_s is None and v.motor_time_constants_s == (0.02, 0.02)
    d.update(motor_time_constant_down=0.04, body_drag=0.01, layout='plus')
    v = vehicle_from_dict(d)
    assert v.motor_time_constants_s == (0.02, 0.04)
    np.testing.assert_array_equal(v.body_drag_frd, [0.01] * 3)
    np.testing.assert_allclose(v.rotor_pos_frd_m, plus_layout(0.2)[0])


def _write(tmp_path, text, name='v.yaml'):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_malformed_yaml_names_file_and_line(tmp_path):
    p = _write(tmp_path, 'name: t\nmass: [1.0\nk_f: 1\n')
    with pytest.raises(VehicleConfigError) as e:
        load_vehicle(str(p))
    assert str(p) in str(e.value) and 'line' in str(e.value) and 'YAML' in str(e.value)


@pytest.mark.parametrize('edit,key', [
    ({'mass': -2.0}, 'mass'), ({'mass': 'heavy'}, 'mass'), ({'k_f': 0.0}, 'k_f'),
    ({'inertia': [0.01, -0.01, 0.02]}, 'inertia'), ({'inertia': [0.01, 0.01]}, 'inertia'),
    ({'inertia': 'x'}, 'inertia'), ({'motor_time_constant': True}, 'motor_time_constant'),
    ({'rotor_speed_max': 10.0}, 'rotor_speed_max'), ({'layout': 'hexa'}, 'layout'),
    ({'motor_time_constant_down': -1.0}, 'motor_time_constant_down'),
    ({'colour': 'red'}, 'colour'),
])
def test_bad_yaml_value_names_file_and_key(tmp_path, edit, key):
    import yaml
    d = _yaml_dict()
    d.update(edit)
    p = _write(tmp_path, yaml.safe_dump(d))
    with pytest.raises(VehicleConfigError) as e:
        load_vehicle(str(p))
    msg = str(e.value)
    assert msg.startswith(str(p)) and f': {key}: ' in msg


@pytest.mark.parametrize('key', ['mass', 'inertia', 'k_f', 'motor_time_constant',
                                 'rotor_speed_max', 'arm_length'])
def test_missing_key(tmp_path, key):
    import yaml
    d = _yaml_dict()
    del d[key]
    p = _write(tmp_path, yaml.safe_dump(d))
    with pytest.raises(VehicleConfigError, match=f'{key}: missing'):
        load_vehicle(str(p))


def test_not_a_mapping_and_missing_file(tmp_path):
    with pytest.raises(VehicleConfigError, match='mapping'):
        load_vehicle(str(_write(tmp_path, '- 1\n- 2\n')))
    with pytest.raises(VehicleConfigError, match='mapping'):
        load_vehicle(str(_write(tmp_path, '', 'empty.yaml')))
    with pytest.raises(VehicleConfigError, match='built-in: crazyflie, x500'):
        load_vehicle('no_such_vehicle')


def _same_vehicle(a: VehicleParams, b: VehicleParams):
    for f in dataclasses.fields(VehicleParams):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


@pytest.mark.parametrize('name', ['crazyflie', 'x500'])
def test_vehicle_to_dict_round_trips(name):
    """vehicle_from_dict(vehicle_to_dict(v)) is v, field by field, bit for bit (what a
    recording carries rebuilds the vehicle); the dict is plain JSON-able data."""
    import json
    v = load_vehicle(name)
    d = json.loads(json.dumps(vehicle_to_dict(v)))
    _same_vehicle(vehicle_from_dict(d), v)


@given(st.floats(0.05, 5.0), st.floats(1e-8, 1e-5), st.floats(1e-10, 1e-6),
       st.one_of(st.none(), st.floats(0.01, 0.2)), st.floats(0.0, 1e-3))
def test_vehicle_to_dict_round_trips_any_vehicle(mass, k_f, k_m, tau_down, k_d):
    """Seeded property: any valid plus-layout vehicle, with and without a spin-down time
    constant, survives the round trip."""
    pos, spin = plus_layout(0.1)
    w_max = 3.0 * math.sqrt(mass * GRAVITY_MPS2 / (4.0 * k_f))   # room to hover
    v = VehicleParams(name='any', mass_kg=mass, inertia_frd_kg_m2=np.diag([1e-3, 2e-3, 3e-3]),
                      rotor_pos_frd_m=pos, rotor_spin=spin, k_f=k_f, k_m=k_m, motor_tau_s=0.03,
                      rotor_speed_min_radps=0.0, rotor_speed_max_radps=w_max, k_d=k_d,
                      body_drag_frd=np.array([0.1, 0.2, 0.3]), motor_tau_down_s=tau_down)
    _same_vehicle(vehicle_from_dict(vehicle_to_dict(v)), v)
