# @package _global_
# The UR5 on its path with a static box (conf/scenario/ur5_path.yaml).
defaults:
  - override /robot: ur5
  - override /scenario: ur5_path
