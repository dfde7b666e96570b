# The paper's arm (SPEC §2-§3, Tables I-II). Geometry and inertia come from the packaged URDF.
_target_: nnmpc.robot.build_robot
urdf: paper4dof
ee_link: null
link_radius: 0.03        # capsule radius of every link, m
gravity: 9.81            # m/s^2 along -z
v_max: 24.0              # motor voltage limit, V
gear_ratios: [0.01, 0.01, 0.1, 0.1]   # R = theta / theta_m
motors:                  # all four alike (a list per joint or a {joint: value} map also works)
  R_a: 6.51              # armature resistance, ohm
  K_E: 0.7               # back-EMF constant, V s/rad
  K_T: 0.5               # torque constant, N m/A
  B_m: 6.4e-3            # motor viscous friction, N m s/rad
  J_m: 0.2               # rotor inertia, kg m^2
friction:                # joint friction D = D_v qd + D_d tanh(qd / smoothing)
  D_v: 1.0
  D_d: 0.5
  smoothing: 0.01
link_masses: null        # override the URDF's link masses (list per link or {link: kg})
