# Open-loop input profile for any arm: seeded random piecewise-constant inputs within
# +-amplitude * u_max per joint (u_max: the robot's, filled in at run time; paper4dof: 24 V).
_target_: nnmpc.scenarios.profiles.RandomInputProfile
_partial_: true
amplitude: ${nnmpc.default:} # fraction of u_max, (0, 1]
hold: ${nnmpc.default:} # s each level is held
seed: ${nnmpc.default:}
