# The paper's arm (docs/model.md#frames, #plant, Tables I-II). Geometry and inertia come from the packaged URDF.
_target_: nnmpc.robot.build_robot
urdf: paper4dof
ee_link: null            # the URDF's single leaf link (ee)
actuator:                # geared DC motors, eq. [12]; per joint: a scalar, a list or {joint: value}
  type: dc_motor
  v_max: 24.0            # voltage bound, V
  gear_ratios: [0.01, 0.01, 0.1, 0.1]   # R = theta / theta_m
  R_a: 6.51              # armature resistance, ohm
  K_E: 0.7               # back-EMF constant, V s/rad
  K_T: 0.5               # torque constant, N m/A
  B_m: 6.4e-3            # motor viscous friction, N m s/rad
  J_m: 0.2               # rotor inertia, kg m^2
friction:                # joint friction [8]: D = D_v qd + D_d tanh(qd / smoothing)
  D_v: 1.0               # N m s/rad
  D_d: 0.5               # N m
  smoothing: 0.01        # rad/s
capsules: chain          # one capsule per link, joint origin to joint origin (docs/model.md#frames)
link_radius: 0.03        # their radius, m
gravity: 9.81            # m/s^2 along -z
link_masses: null        # override the URDF's link masses (list per link or {link: kg})
limits: null             # override the URDF's {lower, upper, velocity, effort} per joint
# Run defaults (the top-level config interpolates them): the paper's T, N_P, N_C and start posture.
sample_time: 0.5         # T, s (docs/model.md#sampling)
horizon: 5               # N_P
control_horizon: 2       # N_C
theta0: [0.0, 0.6, -1.2, 0.6]   # rad (docs/model.md#scenarios)
