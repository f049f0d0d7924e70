# The paper's line task (sec. IV, Fig. 5, 7): Tables I and II, 10 % plant mismatch,
# tip-only noiseless sensing, continuous-time control.
name: line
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
reference:             # r(t) = (0, 0.24) + 0.03 (sin 2 pi 5 t, 0)
  kind: line
  center: [0.0, 0.24]
  amplitude: 0.03
  direction: [1.0, 0.0]
  frequency: 5.0
sim: {duration: 2.0, dt: 1.0e-4}
