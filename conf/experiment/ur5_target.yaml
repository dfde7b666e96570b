# @package _global_
# The UR5 catching a moving target (conf/scenario/ur5_target.yaml).
defaults:
  - override /robot: ur5
  - override /scenario: ur5_target
