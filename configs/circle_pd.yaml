# The circle task with the linear PD outer loop of eq. (14) instead of sliding mode.
# tip-only noiseless sensing, continuous-time control.
name: circle_pd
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
  outer: {kind: pd, kp: 1600.0, kd: 80.0}   # eq. (14): critically damped, 40 1/s double pole
reference:             # r(t) = (0, 0.24) + 0.03 (cos 2 pi 5 t, sin 2 pi 5 t)
  kind: circle
  center: [0.0, 0.24]
  radius: 0.03
  frequency: 5.0
sim: {duration: 2.0, dt: 1.0e-4}
