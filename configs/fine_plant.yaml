# Beyond the paper: unmodelled discretization error. The plant is the same rod with
# N = 60 links (actuators at the same arc-length: links 60 and 30); the model keeps N = 20.
name: fine_plant
# Fields not written here take their defaults, the paper's values (Tables I, II): see docs/spec.md,
# and `rodrun validate` for every value that will run.
model:                 # the rod the controller and observer believe in (Table I defaults)
  N: 20
  actuators: [tip, mid]  # tau_1 on the tip link, tau_2 on the midpoint link (at any N)
plant:                 # the simulated robot: 10 % denser, 10 % softer and less damped
  scale: {density: 1.1, stiffness: 0.9, damping: 0.9}
  N: 60                # actuators follow at the same arc-length fractions
observer:              # Lp, Ld: Table II defaults; starts as an arc (tip angle 0.3 rad), at rest
  sensed_nodes: [tip]  # the tip only (z = y = p_N), at any N
controller:
  output: tip_position
  outer: {kind: sliding_mode}   # eq. (15) with Table II's gains (alpha 40, k 80, c 40, erf): the defaults
reference:             # r(t) = (0, 0.24) + 0.03 (cos 2 pi 5 t, sin 2 pi 5 t)
  kind: circle
  center: [0.0, 0.24]
  radius: 0.03
  frequency: 5.0
sim: {duration: 2.0, dt: 1.0e-4}
