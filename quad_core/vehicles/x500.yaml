# Holybro X500 (V2) as modelled by PX4's Gazebo SITL model 'x500'
# (PX4/PX4-gazebo-models: models/x500_base/model.sdf for mass, inertia and rotor
# poses; models/x500/model.sdf for the MulticopterMotorModel plugin values).
# Converted from Gazebo's FLU base_link to FRD (y and z negated). Rotor numbering
# and spins are PX4's and equal quad_core.vehicle.x_layout: rotor_0 front-right
# CCW, rotor_1 rear-left CCW, rotor_2 front-left CW, rotor_3 rear-right CW.
name: x500
# 2.0 kg base_link + 4 rotor links of 0.0160769 kg each.
mass: 2.0643                # kg
# base_link (0.021667, 0.021667, 0.04) plus the four rotor links by the parallel-axis
# theorem (hubs at |x| = |y| = 0.174 m, 0.06 m above base_link) and their own
# (spin-averaged) inertia: 0.02390, 0.02390, 0.04400.
inertia: [0.0239, 0.0239, 0.0440]      # kg m^2, principal moments, FRD
# Hubs 0.058 m above the combined centre of mass (the rotors lift it by 1.9 mm):
# z_FRD = -0.058. Arm length sqrt(2) * 0.174 = 0.2461 m.
rotor_positions:
  - [ 0.174,  0.174, -0.058]
  - [-0.174, -0.174, -0.058]
  - [ 0.174, -0.174, -0.058]
  - [-0.174,  0.174, -0.058]
rotor_spin: [1, 1, -1, -1]  # +1 CCW seen from above (Gazebo turningDirection ccw)
k_f: 8.54858e-6             # N/(rad/s)^2, Gazebo motorConstant
k_m: 1.3677728e-7           # N m/(rad/s)^2 = momentConstant 0.016 m * motorConstant
motor_time_constant: 0.0125       # s, Gazebo timeConstantUp
motor_time_constant_down: 0.025   # s, Gazebo timeConstantDown
rotor_speed_min: 0.0        # rad/s
rotor_speed_max: 1000.0     # rad/s, Gazebo maxRotVelocity (hover is about 769 rad/s, T/W 1.69)
# Gazebo rotorDragCoefficient: the same linear law, -|w| * c * v_perpendicular per rotor.
k_d: 8.06428e-5             # N/(m/s)/(rad/s)
k_z: 0.0                    # N/(m/s)/(rad/s): the Gazebo model has no vertical rotor drag
# Not in the Gazebo model (velocity_decay is empty): an estimate 0.5 * rho * Cd * A
# with rho = 1.225 kg/m^3, Cd = 1, frontal area 0.03 m^2 (x, y) and top area 0.06 m^2 (z).
# Left out: Gazebo's rollingMomentCoefficient (1e-6, a blade-flapping moment).
body_drag: [0.018, 0.018, 0.037]   # N/(m/s)^2
