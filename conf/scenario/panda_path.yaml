# Franka Panda, path with a static box (docs/model.md#arms): a 0.30 x 0.25 m rectangle in the plane x = 0.45 m
# in front of the robot, one lap at 0.05 m/s after a 3 s hold at its first corner (25 s, 250 samples
# at T = 0.1 s). The box stands beside the path, below the forearm: the obstacle-free motion (the
# hand pointing down, forearm level) runs the forearm into it near the lower right corner; tilting
# the hand and raising the elbow clears it (a clearance-aware IK tracks the whole path exactly with
# 7 cm of clearance). Base frame (panda_link0), z up, m.
_target_: nnmpc.scenarios.Scenario
name: panda_path
duration: 25.0
reference:
  kind: rectangle
  corners: [[0.45, -0.15, 0.55], [0.45, 0.15, 0.55], [0.45, 0.15, 0.30], [0.45, -0.15, 0.30]]
  hold: 3.0
  speed: 0.05
  laps: 1
boxes:
  box: {center: [0.22, 0.20, 0.55], side: 0.10}
spheres: {}
theta0: ${robot.theta0}
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
