# The paper's circle task lifted out of the plane (issue 21): the paper's rod in 3D (Table I, GJ = EI / 1.3),
# clamped along +z, follower moments about both bending axes of the tip and mid links (4 inputs), the
# paper's 10 % mismatch, tip-only 3D sensing, the observer started off the plant's state (an arc).
name: spatial_circle
model:
  kind: spatial
  N: 20
  EI: 0.14             # N m^2, both bending axes; GJ: EI / 1.3 (nu = 0.3), BJ: BI GJ / EI
  rhoA: 0.8            # kg/m
  rhoI: 2.0e-5         # kg m; rhoJ: 2 rhoI (a circular section)
  base: {position: [0.0, 0.0, 0.0], direction: [0.0, 0.0, 1.0], normal: [1.0, 0.0, 0.0]}
  actuators: bending   # d1 and d2 moments at the tip link and the mid link: tip d1, tip d2, mid d1, mid d2
plant:                 # the simulated robot: 10 % denser, 10 % softer and less damped
  scale: {density: 1.1, stiffness: 0.9, damping: 0.9}
observer:
  sensed_nodes: [tip]  # 3D tip position and velocity only
  initial: {shape: arc, tip_angle: 0.3}   # about the base's d1, at rest
controller:
  output: tip_position # m = 3: x, y, z
  outer: {kind: sliding_mode}   # eq. (15), Table II's gains per output axis
reference:             # center 0.24 m along d3, radius 0.03 m, 5 Hz, in the plane of d1 and d2 cos 30 + d3 sin 30
  kind: circle
  center: [0.0, 0.0, 0.24]
  radius: 0.03
  frequency: 5.0
  axes: [[1.0, 0.0, 0.0], [0.0, 0.8660254037844386, 0.5]]
sim: {duration: 2.0, dt: 1.0e-4}
metrics: {window: [0.3, 2.0]}
