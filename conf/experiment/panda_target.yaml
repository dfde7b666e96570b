# @package _global_
# The Franka Panda catching a moving target (conf/scenario/panda_target.yaml).
defaults:
  - override /robot: panda
  - override /scenario: panda_target
