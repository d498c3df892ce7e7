# Bitcraze Crazyflie 2.x: the parameter set RotorPy 3.0 uses
# (rotorpy/vehicles/crazyflie_params.py, which cites Forster 2015 "System
# Identification of the Crazyflie 2.0 Nano Quadrocopter"), converted to this
# project's FRD / X layout (PX4 rotor numbering, see quad_core.vehicle.x_layout;
# RotorPy's FLU rotors r1..r4 with rotor_directions [1,-1,1,-1] are the same
# physical spin pattern: test_vehicle checks the conversion).
# Left out from RotorPy's set: k_h (translational lift) and k_flap (flapping
# moment), both 0.0 for the Crazyflie there; motor_noise_std (0.0 there).
# RotorPy uses g = 9.81 m/s^2, this project GRAVITY_MPS2 = 9.80665, so hover
# speeds differ by 0.02 %.
name: crazyflie
mass: 0.03                  # kg
inertia: [1.43e-5, 1.43e-5, 2.89e-5]   # kg m^2, principal moments, FRD
layout: x
arm_length: 0.043           # m, hub distance from the centre of mass
k_f: 2.3e-8                 # N/(rad/s)^2  (RotorPy k_eta)
k_m: 7.8e-10                # N m/(rad/s)^2
motor_time_constant: 0.072  # s  (RotorPy tau_m)
rotor_speed_min: 0.0        # rad/s
rotor_speed_max: 2500.0     # rad/s
k_d: 1.02506e-6             # N/(m/s)/(rad/s), in-plane rotor drag (RotorPy k_d; Faessler et al. 2018)
k_z: 7.553e-7               # N/(m/s)/(rad/s), vertical rotor drag / induced inflow (RotorPy k_z)
body_drag: [0.0, 0.0, 0.0]  # N/(m/s)^2, quadratic body drag (RotorPy c_Dx, c_Dy, c_Dz: 0)
