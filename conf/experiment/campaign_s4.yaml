# @package _global_
# Campaign over S4 (paper Fig 28): S1 with link 4 heavier by U[1, 3] kg from a time drawn in
# U[15, 40] s (moved onto the sample grid), per robot. The after-change RMSE is taken over the
# 40 s after each robot's own change. Ablations: adaptation=none, disturbance=none.
defaults:
  - override /scenario: mass_change
campaign:
  robots: 16
scenario:
  mass_change: {time: {uniform: [15.0, 40.0]}, link: 4, delta: {uniform: [1.0, 3.0]}}
