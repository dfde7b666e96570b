# @package _global_
# The UR5 on its path with the static box and a moving sphere (conf/scenario/ur5_dynamic.yaml).
defaults:
  - override /robot: ur5
  - override /scenario: ur5_dynamic
