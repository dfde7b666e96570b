# UR5, path with a static box (docs/model.md#arms): a 0.30 x 0.25 m rectangle in the plane x = 0.45 m in front
# of the robot, one lap at 0.05 m/s after a 3 s hold at its first corner (25 s, 250 samples at
# T = 0.1 s). The box stands between the base and the path's lower edge, under the forearm: the
# obstacle-free motion (tool pointing down, elbow up) brings the forearm and wrist 1 into it along
# the lower edge; other postures keep 8 cm and more from it with the tool on the path. Base frame
# (base_link), z up, m.
_target_: nnmpc.scenarios.Scenario
name: ur5_path
duration: 25.0
reference:
  kind: rectangle
  corners: [[0.45, -0.05, 0.55], [0.45, 0.25, 0.55], [0.45, 0.25, 0.30], [0.45, -0.05, 0.30]]
  hold: 3.0
  speed: 0.05
  laps: 1
boxes:
  box: {center: [0.29, 0.14, 0.34], side: 0.10}
spheres: {}
theta0: ${robot.theta0}
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
