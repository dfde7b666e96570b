# @package _global_
# Campaign over S2 (paper Figs 15-21): the rectangle path with cube A and the moving sphere, each
# robot with its own draw of the cube's place, the sphere's phase (the start of its clock,
# eqs. [50]-[51]) and the start posture. campaign.robots=256 for the README's bar. Sizes may be
# drawn too (e.g. scenario.boxes.cube_a.side={uniform:[0.12,0.16]}): the solver then gets
# per-robot obstacle sizes.
defaults:
  - override /scenario: rectangle_dynamic
campaign:
  robots: 16
scenario:
  boxes:
    cube_a:
      center: [{uniform: [0.27, 0.33]}, {uniform: [-0.24, -0.16]}, {uniform: [0.17, 0.23]}]
      side: 0.14
  spheres:
    sphere: {radius: 0.1, motion: {kind: paper_sphere, t0: {uniform: [0.0, 20.0]}}}
  theta0: [{uniform: [-0.1, 0.1]}, {uniform: [0.5, 0.7]}, {uniform: [-1.3, -1.1]}, {uniform: [0.5, 0.7]}]
