# Franka Panda, path with the static box and a moving sphere (docs/model.md#arms): panda_path plus a sphere
# (r = 0.07 m) that crosses the workspace from left to right at 0.06 m/s, 0.80 m high, above the
# path's upper edge: it passes through the forearm of the obstacle-free motion at t = 5-10 s while
# the end effector runs along that edge; lowering the forearm and tilting the hand lets it by.
defaults:
  - panda_path
name: panda_dynamic
spheres:
  sphere:
    radius: 0.07
    motion: {kind: linear, start: [0.32, 0.45, 0.80], velocity: [0.0, -0.06, 0.0]}
