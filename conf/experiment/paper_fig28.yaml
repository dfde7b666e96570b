# @package _global_
# Paper Fig 28: S4, link 4 heavier by scenario.mass_delta kg (default 2) at t = 20 s.
defaults:
  - override /scenario: mass_change
