# S1 (paper Figs 6-14): rectangle in x = 0.6 m, 10 s hold, 0.04 m/s, two laps; cube A.
_target_: nnmpc.scenarios.Scenario
name: rectangle_static
duration: 110.0
reference:
  kind: rectangle
  corners: [[0.6, -0.3, 0.5], [0.6, 0.3, 0.5], [0.6, 0.3, 0.1], [0.6, -0.3, 0.1]]
  hold: 10.0
  speed: 0.04
  laps: 2
boxes:
  cube_a: {center: [0.30, -0.20, 0.20], side: 0.14}
spheres: {}
theta0: [0.0, 0.6, -1.2, 0.6]
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
