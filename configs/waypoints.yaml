# Beyond the paper: a point-to-point task. The tip visits four waypoints of a 6 cm square
# (C2 spline, at rest at the start and the end), starting from where the straight rod's tip is.
name: waypoints
# Fields not written here take their defaults, the paper's values (Tables I, II): see docs/spec.md,
# and `rodrun validate` for every value that will run.
model:                 # the rod the controller and observer believe in (Table I defaults)
  N: 20
  actuators: [tip, mid]  # tau_1 on the tip link, tau_2 on the midpoint link (at any N)
plant:                 # the simulated robot: 10 % denser, 10 % softer and less damped
  scale: {density: 1.1, stiffness: 0.9, damping: 0.9}
observer:              # Lp, Ld: Table II defaults; starts as an arc (tip angle 0.3 rad), at rest
  sensed_nodes: [tip]  # the tip only (z = y = p_N), at any N
controller:
  output: tip_position
  outer: {kind: sliding_mode}   # eq. (15) with Table II's gains (alpha 40, k 80, c 40, erf): the defaults
reference:             # spline through (t_i, p_i); held at the last point after 1.6 s
  kind: waypoints
  times: [0.0, 0.4, 0.8, 1.2, 1.6]                                   # s
  points: [[0.0, 0.275], [0.03, 0.24], [0.0, 0.21], [-0.03, 0.24], [0.0, 0.24]]   # m
  bc: clamped
sim: {duration: 2.0, dt: 1.0e-4}
