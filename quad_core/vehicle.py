"""Vehicle model: parameters as validated data, and the mixer (allocation matrix).

This module is the one place for the rotor geometry and the map between rotor
speeds and the body wrench; the simulator, the flatness map and the controller
all use :class:`VehicleParams` and its mixer.

Rotor model (FRD body frame, per rotor i at position r_i, spin direction s_i):
  thrust    f_i   = k_f w_i^2            along -z_FRD (up)
  moment    tau_i = r_i x (0, 0, -f_i) + (0, 0, s_i k_m w_i^2)
s_i = +1 for a rotor turning counter-clockwise seen from above: its drag torque
on the body points down (+z_FRD), i.e. positive (nose-right) yaw.
For a plus layout this gives exactly doc 000's quadrotor model
(tau_phi = l b (w4^2 - w2^2), ...) up to its rotor numbering; see test_vehicle.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad_core.constants import GRAVITY_MPS2

VEHICLE_DIR = Path(__file__).parent / 'vehicles'


class VehicleConfigError(ValueError):
    """A vehicle parameter set is invalid (one clear line: file, key, reason)."""


@dataclass(frozen=True)
class VehicleParams:
    """Quadrotor parameters, SI units, body frame FRD.

    Attributes:
      name: label.
      mass_kg: total mass [kg].
      inertia_frd_kg_m2: (3, 3) inertia about the centre of mass in FRD [kg m^2].
      rotor_pos_frd_m: (4, 3) rotor hub positions in FRD [m].
      rotor_spin: (4,) +1 counter-clockwise seen from above, -1 clockwise.
      k_f: thrust coefficient [N/(rad/s)^2].
      k_m: drag-torque coefficient [N m/(rad/s)^2].
      motor_tau_s: first-order motor time constant [s] (spin-up, and spin-down
        too unless motor_tau_down_s is given).
      rotor_speed_min_radps, rotor_speed_max_radps: speed limits [rad/s].
      k_d: in-plane rotor drag coefficient [N/(m/s)/(rad/s)] (Faessler 2018 form).
      k_z: vertical rotor drag (induced inflow) coefficient [N/(m/s)/(rad/s)].
      body_drag_frd: (3,) quadratic body drag coefficients c [N/(m/s)^2] such that
        F_frd = -|v_rel| * (c_x v_x, c_y v_y, c_z v_z), |v_rel| the Euclidean norm of
        the air-relative velocity in FRD (RotorPy's parasitic drag, c_Dx/c_Dy/c_Dz);
        zero disables.
      motor_tau_down_s: optional spin-down time constant [s] (PX4/Gazebo models
        brake slower than they spin up); None = motor_tau_s.

    Rotor drag (Faessler et al. 2018, RotorPy's "H force"): rotor i with speed w_i and
    air-relative hub velocity u_i (FRD) feels -w_i * (k_d u_x, k_d u_y, k_z u_z),
    applied at the hub; quad_sim.dynamics implements it.
    """
    name: str
    mass_kg: float
    inertia_frd_kg_m2: np.ndarray
    rotor_pos_frd_m: np.ndarray
    rotor_spin: np.ndarray
    k_f: float
    k_m: float
    motor_tau_s: float
    rotor_speed_min_radps: float
    rotor_speed_max_radps: float
    k_d: float = 0.0
    k_z: float = 0.0
    body_drag_frd: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    motor_tau_down_s: float | None = None

    def __post_init__(self):
        _validate(self)
        # Derived, cached quantities (frozen dataclass: set through object.__setattr__).
        J = np.array(self.inertia_frd_kg_m2, dtype=float)
        object.__setattr__(self, 'inertia_frd_kg_m2', J)
        for a in ('rotor_pos_frd_m', 'rotor_spin', 'body_drag_frd'):
            # Own copies, so freezing them below never freezes a caller's array.
            object.__setattr__(self, a, np.array(getattr(self, a), dtype=float))
        object.__setattr__(self, 'inertia_inv_frd', np.linalg.inv(J))
        M = mixer_matrix(self.rotor_pos_frd_m, self.rotor_spin, self.k_f, self.k_m)
        object.__setattr__(self, 'mixer', M)
        object.__setattr__(self, 'mixer_inv', np.linalg.inv(M))
        for a in ('inertia_frd_kg_m2', 'inertia_inv_frd', 'mixer', 'mixer_inv',
                  'rotor_pos_frd_m', 'rotor_spin', 'body_drag_frd'):
            getattr(self, a).setflags(write=False)

    # -- derived quantities -------------------------------------------------
    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_MPS2

    @property
    def hover_rotor_speed_radps(self) -> float:
        """Rotor speed at which the four rotors exactly carry the weight [rad/s]."""
        return float(np.sqrt(self.weight_n / (4.0 * self.k_f)))

    @property
    def motor_time_constants_s(self) -> tuple[float, float]:
        """(spin-up, spin-down) first-order motor time constants [s]."""
        down = self.motor_tau_s if self.motor_tau_down_s is None else self.motor_tau_down_s
        return float(self.motor_tau_s), float(down)

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.k_f * self.rotor_speed_max_radps ** 2

    def wrench_from_rotor_speeds(self, w_radps) -> np.ndarray:
        """[T, tau_x, tau_y, tau_z]: collective thrust T [N] (along -z_FRD, so T > 0
        lifts) and torques in FRD [N m] produced by rotor speeds w [rad/s]."""
        w = np.asarray(w_radps, dtype=float)
        return self.mixer @ (w * w)

    def rotor_speeds_sq_from_wrench(self, wrench) -> np.ndarray:
        """Unconstrained inverse: squared rotor speeds [(rad/s)^2] giving the wrench
        [T, tau_x, tau_y, tau_z]. May be negative or above the limit; saturation
        is the allocator's job (quad_control.allocation)."""
        return self.mixer_inv @ np.asarray(wrench, dtype=float)


def mixer_matrix(rotor_pos_frd_m, rotor_spin, k_f: float, k_m: float) -> np.ndarray:
    """Allocation matrix M with [T, tau_x, tau_y, tau_z] = M @ w^2, built from the
    rotor geometry (so plus and X layouts both come from the same code).

    Row 0: T = sum k_f w_i^2 (positive up, i.e. force -T along z_FRD).
    Rows 1-3: r_i x (0, 0, -k_f w_i^2) = (-y_i k_f, x_i k_f, 0) w_i^2, plus the
    reaction torque s_i k_m w_i^2 about z_FRD.
    """
    P = np.asarray(rotor_pos_frd_m, dtype=float)
    s = np.asarray(rotor_spin, dtype=float)
    M = np.zeros((4, 4))
    M[0, :] = k_f
    M[1, :] = -P[:, 1] * k_f
    M[2, :] = P[:, 0] * k_f
    M[3, :] = s * k_m
    return M


def x_layout(arm_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions and spins of an X quad (PX4 numbering, 0-based):
    rotor_0 front-right CCW, rotor_1 rear-left CCW, rotor_2 front-left CW,
    rotor_3 rear-right CW."""
    c = arm_m / np.sqrt(2.0)
    pos = np.array([[c, c, 0.0], [-c, -c, 0.0], [c, -c, 0.0], [-c, c, 0.0]])
    spin = np.array([1.0, 1.0, -1.0, -1.0])
    return pos, spin


def plus_layout(arm_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions and spins of a plus quad: rotor_0 front CCW, rotor_1 rear CCW,
    rotor_2 right CW, rotor_3 left CW (opposite rotors share a spin)."""
    pos = np.array([[arm_m, 0.0, 0.0], [-arm_m, 0.0, 0.0], [0.0, arm_m, 0.0], [0.0, -arm_m, 0.0]])
    spin = np.array([1.0, 1.0, -1.0, -1.0])
    return pos, spin


# ---------------------------------------------------------------------------
# validation and loading
# ---------------------------------------------------------------------------

def _fail(where: str, key: str, why: str):
    raise VehicleConfigError(f'{where}: {key}: {why}')


def _validate(p: VehicleParams, where: str = 'vehicle'):
    where = f'vehicle {p.name!r}' if where == 'vehicle' else where

    def positive(key):
        v = getattr(p, key)
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            _fail(where, key, f'must be a finite number > 0, got {v!r}')

    def non_negative(key):
        v = getattr(p, key)
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            _fail(where, key, f'must be a finite number >= 0, got {v!r}')

    for k in ('mass_kg', 'k_f', 'k_m', 'motor_tau_s', 'rotor_speed_max_radps'):
        positive(k)
    for k in ('rotor_speed_min_radps', 'k_d', 'k_z'):
        non_negative(k)
    if p.motor_tau_down_s is not None:
        positive('motor_tau_down_s')
    if p.rotor_speed_min_radps >= p.rotor_speed_max_radps:
        _fail(where, 'rotor_speed_min_radps', 'must be below rotor_speed_max_radps')
    J = np.asarray(p.inertia_frd_kg_m2, dtype=float)
    if J.shape != (3, 3) or not np.all(np.isfinite(J)):
        _fail(where, 'inertia', f'must be a finite 3x3 matrix, got shape {J.shape}')
    if np.max(np.abs(J - J.T)) > 1e-12 * max(1.0, np.max(np.abs(J))):
        _fail(where, 'inertia', 'must be symmetric')
    if np.min(np.linalg.eigvalsh(J)) <= 0:
        _fail(where, 'inertia', 'must be positive definite')
    # No triangle-inequality check on the principal moments: the published
    # Crazyflie set (Ixx + Iyy = 2.86e-5 < Izz = 2.89e-5) violates it slightly.
    P = np.asarray(p.rotor_pos_frd_m, dtype=float)
    if P.shape != (4, 3) or not np.all(np.isfinite(P)):
        _fail(where, 'rotor_positions', f'must be 4 finite [x, y, z] rows, got shape {P.shape}')
    s = np.asarray(p.rotor_spin, dtype=float)
    if s.shape != (4,) or not np.all(np.isin(s, (-1.0, 1.0))):
        _fail(where, 'rotor_spin', 'must be four entries, each +1 (CCW) or -1 (CW)')
    if abs(s.sum()) > 0:
        _fail(where, 'rotor_spin', 'needs two CCW and two CW rotors for yaw balance')
    b = np.asarray(p.body_drag_frd, dtype=float)
    if b.shape != (3,) or not np.all(np.isfinite(b)) or np.any(b < 0):
        _fail(where, 'body_drag', 'must be three finite coefficients >= 0')
    M = mixer_matrix(P, s, p.k_f, p.k_m)
    if abs(np.linalg.det(M)) < 1e-300 or np.linalg.cond(M) > 1e12:
        _fail(where, 'rotor_positions', 'rotor geometry gives a singular mixer')
    if p.hover_rotor_speed_radps >= p.rotor_speed_max_radps:
        _fail(where, 'rotor_speed_max_radps', 'is too low to hover (hover speed '
              f'{p.hover_rotor_speed_radps:.1f} rad/s)')


_KEYS = {'name', 'mass', 'inertia', 'layout', 'arm_length', 'rotor_positions', 'rotor_spin',
         'k_f', 'k_m', 'motor_time_constant', 'rotor_speed_min', 'rotor_speed_max',
         'k_d', 'k_z', 'body_drag', 'motor_time_constant_down'}

# VehicleParams field -> YAML key, so errors from loading a file name the file's key.
_FIELD_TO_KEY = {'mass_kg': 'mass', 'inertia_frd_kg_m2': 'inertia',
                 'rotor_pos_frd_m': 'rotor_positions', 'motor_tau_s': 'motor_time_constant',
                 'motor_tau_down_s': 'motor_time_constant_down',
                 'rotor_speed_min_radps': 'rotor_speed_min',
                 'rotor_speed_max_radps': 'rotor_speed_max', 'body_drag_frd': 'body_drag'}


def vehicle_from_dict(d: dict, where: str = 'vehicle') -> VehicleParams:
    """Build VehicleParams from a plain mapping (the YAML schema in
    quad_core/vehicles/*.yaml). Raises VehicleConfigError naming the key."""
    if not isinstance(d, dict):
        raise VehicleConfigError(f'{where}: top level must be a mapping')
    unknown = set(d) - _KEYS
    if unknown:
        _fail(where, sorted(unknown)[0], f'unknown key (known: {", ".join(sorted(_KEYS))})')
    for k in ('mass', 'inertia', 'k_f', 'k_m', 'motor_time_constant', 'rotor_speed_max'):
        if k not in d:
            _fail(where, k, 'missing')

    def num(k, default=None):
        v = d.get(k, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            _fail(where, k, f'must be a number, got {v!r}')
        return float(v)

    def arr(k, shape):
        try:
            a = np.array(d[k], dtype=float)
        except (TypeError, ValueError):
            _fail(where, k, f'must be numbers of shape {shape}')
        return a

    inertia = arr('inertia', (3,))
    if inertia.shape == (3,):
        inertia = np.diag(inertia)
    if 'rotor_positions' in d:
        pos = arr('rotor_positions', (4, 3))
        spin = arr('rotor_spin', (4,)) if 'rotor_spin' in d else None
        if spin is None:
            _fail(where, 'rotor_spin', 'required with rotor_positions')
    else:
        layout = d.get('layout', 'x')
        if layout not in ('x', 'plus'):
            _fail(where, 'layout', f"must be 'x' or 'plus', got {layout!r}")
        if 'arm_length' not in d:
            _fail(where, 'arm_length', 'missing (or give rotor_positions)')
        arm = num('arm_length')
        if not arm > 0:
            _fail(where, 'arm_length', 'must be > 0')
        pos, spin = (x_layout if layout == 'x' else plus_layout)(arm)
    body_drag = arr('body_drag', (3,)) if 'body_drag' in d else np.zeros(3)
    if body_drag.shape == ():
        body_drag = np.full(3, float(body_drag))
    try:
        return VehicleParams(
            name=str(d.get('name', where)), mass_kg=num('mass'), inertia_frd_kg_m2=inertia,
            rotor_pos_frd_m=pos, rotor_spin=spin, k_f=num('k_f'), k_m=num('k_m'),
            motor_tau_s=num('motor_time_constant'),
            rotor_speed_min_radps=num('rotor_speed_min', 0.0),
            rotor_speed_max_radps=num('rotor_speed_max'),
            k_d=num('k_d', 0.0), k_z=num('k_z', 0.0), body_drag_frd=body_drag,
            motor_tau_down_s=(num('motor_time_constant_down')
                              if 'motor_time_constant_down' in d else None))
    except VehicleConfigError as e:
        # Re-word with the file name instead of the vehicle name, and the YAML key
        # instead of the dataclass field.
        msg = str(e).split(': ', 1)[1] if ': ' in str(e) else str(e)
        key, _, why = msg.partition(': ')
        if why:
            msg = f'{_FIELD_TO_KEY.get(key, key)}: {why}'
        raise VehicleConfigError(f'{where}: {msg}') from None


def vehicle_to_dict(p: VehicleParams) -> dict:
    """The inverse of :func:`vehicle_from_dict`: ``p`` in the YAML schema (explicit
    rotor_positions and rotor_spin, the full 3x3 inertia), plain floats and lists, so
    vehicle_from_dict(vehicle_to_dict(p)) has every field of ``p``. A recording carries
    this (quad_ros.param_record)."""
    d = {'name': p.name, 'mass': float(p.mass_kg),
         'inertia': np.asarray(p.inertia_frd_kg_m2, dtype=float).tolist(),
         'rotor_positions': np.asarray(p.rotor_pos_frd_m, dtype=float).tolist(),
         'rotor_spin': np.asarray(p.rotor_spin, dtype=float).tolist(),
         'k_f': float(p.k_f), 'k_m': float(p.k_m), 'motor_time_constant': float(p.motor_tau_s),
         'rotor_speed_min': float(p.rotor_speed_min_radps),
         'rotor_speed_max': float(p.rotor_speed_max_radps),
         'k_d': float(p.k_d), 'k_z': float(p.k_z),
         'body_drag': np.asarray(p.body_drag_frd, dtype=float).tolist()}
    if p.motor_tau_down_s is not None:
        d['motor_time_constant_down'] = float(p.motor_tau_down_s)
    return d


def load_vehicle(name_or_path: str) -> VehicleParams:
    """Load a vehicle by built-in name ('crazyflie', 'x500') or YAML file path."""
    import yaml  # local: keep module import light

    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = VEHICLE_DIR / f'{name_or_path}.yaml'
    if not p.is_file():
        known = ', '.join(sorted(x.stem for x in VEHICLE_DIR.glob('*.yaml')))
        raise VehicleConfigError(f'{name_or_path}: no such vehicle file (built-in: {known})')
    try:
        with open(p, encoding='utf-8') as f:
            d = yaml.safe_load(f)
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        line = f' line {mark.line + 1}' if mark else ''
        raise VehicleConfigError(f'{p}:{line}: not valid YAML') from None
    except OSError as e:
        raise VehicleConfigError(f'{p}: cannot read ({e.strerror})') from None
    return vehicle_from_dict(d, where=str(p))
