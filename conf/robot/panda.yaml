# Franka Emika Panda, 7 joints (docs/model.md#arms), from example-robot-data's panda_collision.urdf: the
# inertials of panda.urdf with primitive collision shapes (cylinders and spheres), which become
# the capsules. The fingers (prismatic, beyond the end effector) are held closed and lumped into
# link 7 with the hand.
_target_: nnmpc.robot.build_robot
urdf: panda
ee_link: panda_hand_tcp  # the tool centre point between the fingers, 0.1034 m past the flange
actuator:                # ideal joint torques bounded by the URDF efforts: 87 N m (joints 1-4), 12 N m (5-7)
  type: torque
  u_max: null            # N m per joint; null: the URDF's effort limits
  armature: 0.1          # reflected rotor inertia per joint, kg m^2 (MuJoCo Menagerie's Panda value)
  gravity_compensation: true  # commands are on top of the robot's own gravity compensation, as libfranka's torques are
friction:                # viscous joint damping, N m s/rad (MuJoCo Menagerie's Panda value); no Coulomb term
  D_v: 1.0
  D_d: 0.0
  smoothing: 0.01
capsules: auto           # the URDF's cylinders and spheres on links 1-7 (36 shapes; 12 capsules once those inside others go)
link_radius: 0.03        # only for links without collision shapes (none here)
gravity: 9.81
link_masses: null
limits: null             # the URDF's: joint 4 in [-3.0718, -0.0698] rad, joint 6 in [-0.0175, 3.7525] rad
# Run defaults. A torque-driven 7-joint arm reacts in tens of ms, not seconds: a shorter period
# and a longer horizon than the paper's arm (docs/model.md#run-defaults: T = 0.1 s, N_P = 10, N_C = 3; to be
# tuned by measurement).
sample_time: 0.1
horizon: 10
control_horizon: 3
# Franka's "ready" posture [0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4]: inside the limits, elbow bent,
# smallest singular value of the 6x6 end-effector Jacobian 0.22 (away from singularities).
theta0: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
