# Beyond the paper: the circle task with actuator saturation at 5 N m and a 0.1 s ramp-in
# from the plant's initial tip position (avoids the initial torque spike of a reference jump).
name: torque_limited
seed: 0
model:                 # the rod the controller and observer believe in (Table I)
  EI: 0.14             # N m^2
  BI: 0.003            # N m^2 s
  rhoA: 0.8            # kg/m
  rhoI: 0.0            # kg m
  L: 0.275             # m
  N: 20
  base: {x: 0.0, y: 0.0, theta: 1.5707963267948966}   # rod along +y, tip at (0, 0.275)
  actuators: [20, 10]  # tau_1 on the tip link, tau_2 on the midpoint link
  gravity: [0.0, 0.0]  # m/s^2
plant:                 # the simulated robot: 10 % denser, 10 % softer and less damped
  scale: {density: 1.1, stiffness: 0.9, damping: 0.9}
  initial: {shape: straight}          # at rest
observer:              # Table II; starts as an arc, at rest
  Lp: 0.5              # N/m
  Ld: 0.1              # N s/m
  sensed_nodes: [20]   # the tip only (z = y = p_N)
  initial: {shape: arc, tip_angle: 0.3}
controller:
  output: tip_position
  beta: 0.1
  outer: {kind: sliding_mode, alpha: 40.0, k: 80.0, c: 40.0, smoothing: erf}   # eq. (15), Table II
  rate_hz: null        # every plant step (continuous-time, as in the paper)
  torque_limit: [5.0, 5.0]   # N m per actuator (tau_1, tau_2)
sensors: {position_noise: 0.0, velocity_noise: 0.0, rate_hz: null}
reference:             # r(t) = (0, 0.24) + 0.03 (cos 2 pi 5 t, sin 2 pi 5 t)
  kind: circle
  center: [0.0, 0.24]
  radius: 0.03
  frequency: 5.0
  ramp_in: 0.1         # s
sim: {duration: 2.0, dt: 1.0e-4}
metrics: {window: [0.3, null]}
