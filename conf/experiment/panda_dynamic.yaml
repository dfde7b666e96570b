# @package _global_
# The Franka Panda on its path with the static box and a moving sphere (conf/scenario/panda_dynamic.yaml).
defaults:
  - override /robot: panda
  - override /scenario: panda_dynamic
