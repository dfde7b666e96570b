# S4 (paper Fig 28): S1 with link 4's mass raised at t = 20 s. The paper's +20 kg exceeds the
# motors (scenario.mass_delta=20 selects it, with the actuator warning); the default is +2 kg.
defaults:
  - rectangle_static
name: mass_change
mass_change: {time: 20.0, link: 4, delta: 2.0}
mass_delta: null
