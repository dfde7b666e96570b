# S2 (paper Figs 15-21): S1 plus the moving sphere [50]-[51], its clock started at the end of the hold.
defaults:
  - rectangle_static
name: rectangle_dynamic
spheres:
  sphere: {radius: 0.1, motion: paper_sphere, t0: 10.0}
