# S3 (paper Figs 22-27): catch the target [52]-[53] among cube A, cube C and the sphere; 60 s.
_target_: nnmpc.scenarios.Scenario
name: moving_target
duration: 60.0
reference: {kind: paper_target}
boxes:
  cube_a: {center: [0.30, -0.20, 0.20], side: 0.14}
  cube_c: {center: [0.00, 0.00, 0.40], side: 0.20}
spheres:
  sphere: {radius: 0.1, motion: paper_sphere, t0: 10.0}
theta0: [0.0, 0.6, -1.2, 0.6]
capture_radius: ${nnmpc.default:} # caught: D_P below this ...
capture_hold: ${nnmpc.default:} # ... for this many seconds in a row
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
