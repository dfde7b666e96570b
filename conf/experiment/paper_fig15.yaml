# @package _global_
# Paper Figs 15-21: S2, the rectangle path with cube A and the moving sphere.
defaults:
  - override /scenario: rectangle_dynamic
