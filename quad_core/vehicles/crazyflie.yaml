# Bitcraze Crazyflie 2.x: the parameter set RotorPy 3.0 uses
# (rotorpy/vehicles/crazyflie_params.py), converted to this project's FRD / X layout.
name: crazyflie
mass: 0.03                  # kg
inertia: [1.43e-5, 1.43e-5, 2.89e-5]   # kg m^2, principal moments, FRD
layout: x
arm_length: 0.043           # m, hub distance from the centre of mass
k_f: 2.3e-8                 # N/(rad/s)^2
k_m: 7.8e-10                # N m/(rad/s)^2
motor_time_constant: 0.072  # s
rotor_speed_min: 0.0        # rad/s
rotor_speed_max: 2500.0     # rad/s
k_d: 1.025e-6               # N/(m/s)/(rad/s), in-plane rotor drag (Faessler et al. 2018)
k_z: 7.55e-7                # N/(m/s)/(rad/s), vertical rotor drag
body_drag: [0.0, 0.0, 0.0]  # N/(m/s)^2, quadratic body drag (off)
