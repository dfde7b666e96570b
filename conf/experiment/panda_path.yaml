# @package _global_
# The Franka Panda on its path with a static box (conf/scenario/panda_path.yaml).
defaults:
  - override /robot: panda
  - override /scenario: panda_path
