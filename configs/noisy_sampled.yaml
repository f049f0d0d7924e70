# Beyond the paper: the circle task with noisy tip sensing (0.1 mm, 5 mm/s std) and
# sampled-data control at 5 kHz with zero-order hold (the loop needs >= 5 kHz).
name: noisy_sampled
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
  rate_hz: 5000.0      # Hz, zero-order hold on u (2 plant steps per tick)
sensors: {position_noise: 1.0e-4, velocity_noise: 5.0e-3, rate_hz: null}   # m, m/s; sampled every control tick
reference:             # r(t) = (0, 0.24) + 0.03 (cos 2 pi 5 t, sin 2 pi 5 t)
  kind: circle
  center: [0.0, 0.24]
  radius: 0.03
  frequency: 5.0
sim: {duration: 2.0, dt: 1.0e-4}
