# @package _global_
# Paper Figs 6-14: S1, the rectangle path with static cube A.
defaults:
  - override /scenario: rectangle_static
