# UR5, path with the static box and a moving sphere (docs/model.md#arms): ur5_path plus a sphere (r = 0.07 m)
# crossing the workspace from left to right at 0.06 m/s, 0.65 m high, above the path's upper edge:
# it passes through wrist 1 and the forearm of the obstacle-free motion at t = 6-10 s while the
# tool runs along that edge; postures with the tool on the path keep 13 cm and more from it.
defaults:
  - ur5_path
name: ur5_dynamic
spheres:
  sphere:
    radius: 0.07
    motion: {kind: linear, start: [0.25, 0.55, 0.65], velocity: [0.0, -0.06, 0.0]}
