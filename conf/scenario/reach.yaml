# S0: one static target point, no obstacles, 20 s (a smoke scenario).
_target_: nnmpc.scenarios.Scenario
name: reach
duration: 20.0
reference: {kind: point, point: [0.5, 0.3, 0.4]}
boxes: {}
spheres: {}
theta0: [0.0, 0.6, -1.2, 0.6]
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
