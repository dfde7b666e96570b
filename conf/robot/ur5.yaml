# Universal Robots UR5, 6 joints (docs/model.md#arms), from example-robot-data's ur5_robot.urdf. Its collision
# shapes are meshes, so the capsules are declared here, per URDF link, in that link's frame (m).
# They were fitted to the collision STLs (nnmpc.robot.collision.fit_capsule on points sampled on the
# mesh surfaces; a tube plus the two joint housings for the upper arm and forearm), rounded to mm
# with 2 mm added to each radius; tests/test_robot_collision.py checks that they contain the meshes.
_target_: nnmpc.robot.build_robot
urdf: ur5
ee_link: tool0           # the tool flange, 0.0823 m past wrist 3
actuator:                # ideal joint torques bounded by the URDF efforts: 150 N m (joints 1-3), 28 N m (4-6)
  type: torque
  u_max: null
  armature: 0.1          # reflected rotor inertia per joint, kg m^2 (not identified; as for the Panda)
  gravity_compensation: true  # commands on top of the controller's own gravity compensation (as for the Panda)
friction:                # viscous joint damping, N m s/rad (not identified; as for the Panda)
  D_v: 1.0
  D_d: 0.0
  smoothing: 0.01
capsules:
  shoulder_link:
    - {from: [0, 0.011, 0.001], to: [0, 0.005, -0.011], radius: 0.086}
  upper_arm_link:
    - {from: [0, 0, 0], to: [0, 0, 0.425], radius: 0.053}
    - {from: [0, -0.014, 0.008], to: [0, 0.001, 0.015], radius: 0.087}
    - {from: [-0.001, -0.013, 0.417], to: [0, 0, 0.411], radius: 0.087}
  forearm_link:
    - {from: [0, 0, 0], to: [0, 0, 0.392], radius: 0.041}
    - {from: [0, 0.028, -0.001], to: [0, 0.009, 0.045], radius: 0.067}
    - {from: [0, -0.005, 0.357], to: [0, -0.005, 0.395], radius: 0.067}
  wrist_1_link:
    - {from: [0, 0.089, -0.01], to: [0, 0.09, 0.009], radius: 0.059}
  wrist_2_link:
    - {from: [0, -0.01, 0.09], to: [0, 0.01, 0.091], radius: 0.058}
  wrist_3_link:
    - {from: [0, 0.065, 0], to: [0, 0.065, 0.002], radius: 0.044}
link_radius: 0.03
gravity: 9.81
link_masses: null
limits: null             # the URDF's: +-2 pi for every joint but the elbow (+-pi)
# Run defaults (docs/model.md#run-defaults: T = 0.1 s, N_P = 10, N_C = 3 to start with; to be tuned by measurement).
sample_time: 0.1
horizon: 10
control_horizon: 3
# The usual UR "home" posture [0, -pi/2, pi/2, -pi/2, -pi/2, 0]: elbow up, tool pointing down,
# end effector at (0.49, 0.11, 0.43) m; smallest singular value of the 6x6 Jacobian 0.23.
theta0: [0.0, -1.5707963267948966, 1.5707963267948966, -1.5707963267948966, -1.5707963267948966, 0.0]
