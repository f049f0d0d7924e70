# A tendon-driven continuum robot's tip circling about its axis (issue 21): the two-segment robot of
# configs/tendon/two_segment.yaml (Rao, Peyron, Lilge and Burgner-Kahrs, Frontiers in Robotics and AI 2021:
# 2 x 0.2 m, 10 mm routing radius, tendons at 90, -30, 210 deg in both segments, E 54 GPa, nu 0.3, backbone
# radius 0.7 mm, gravity off), six tensions limited to [0.5, 20] N through the bounded allocation
# (eq. 13 with one-sided bounds), the plant 10 % softer, tip-only 3D sensing.
name: tdcr_circle
model:
  kind: spatial
  N: 20
  L: 0.4
  section: {E: 5.4e+10, nu: 0.3, density: 6450.0, outer_radius: 0.0007}  # EI, GJ (the masses: below)
  rhoA: 0.0215  # kg/m: backbone + 0.2 g disks every 20 mm
  rhoI: 4.0e-7  # kg m
  rhoJ: 8.0e-7  # kg m
  BI: 1.0e-4    # N m^2 s
  base: {position: [0.0, 0.0, 0.0], direction: [0.0, 0.0, 1.0]}  # d1 = +x, d2 = +y at the base
  gravity: [0.0, 0.0, 0.0]
  tendons:
    - kind: segments
      segments: [0.5, tip]  # segment 1 ends at 0.2 m (link 10), segment 2 at the tip
      offsets: [0.01, 0.01, 0.01]
      angles: [1.5707963267948966, -0.5235987755982988, 3.6651914291880923]  # 90, -30, 210 deg
      limits: [0.5, 20.0]
plant:
  scale: {stiffness: 0.9}  # 10 % softer
observer:
  sensed_nodes: [tip]
controller:
  output: tip_position
  outer: {kind: sliding_mode}
  beta: 1.0e-4          # the allocation's damping: min |J u - a|^2 + beta |u - T_min|^2
reference:              # radius 0.06 m about the rod's axis, in the plane z = 0.39 m, 1 Hz, ramped in over 0.5 s
  kind: circle
  center: [0.0, 0.0, 0.39]
  radius: 0.06
  frequency: 1.0
  normal: [0.0, 0.0, 1.0]
  ramp_in: 0.5
sim: {duration: 3.0, dt: 1.0e-4}
metrics: {window: [1.0, 3.0]}
