# @package _global_
# Paper Figs 22-27: S3, catching the moving target among cube A, cube C and the sphere.
defaults:
  - override /scenario: moving_target
