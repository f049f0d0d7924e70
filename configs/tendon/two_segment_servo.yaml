# The two-segment robot of two_segment.yaml (Rao, Peyron, Lilge and Burgner-Kahrs, Frontiers in Robotics
# and AI 2021) with its six tendons pulled by position-controlled servos (issue 20's displacement drive):
# the inputs are the pulls d (m), in list order (segment 1's three, then segment 2's), and each tendon is
# a spring that goes slack, T = max(0, pretension + k_t (d + l(q) - l0)), l0 its straight path length.
# The tendons: stainless-steel wire (AISI 304, E = 193 GPa: ASM Aerospace Specification Metals / MatWeb
# data sheet for 304 stainless) of 0.3 mm diameter (area 7.07e-8 m^2), so k_t = E area / l0: 68 kN/m for
# segment 1's tendons (l0 = 0.2 m) and 34 kN/m for segment 2's (0.4 m); rodrun validate prints them.
# Pretension 0.5 N (the tension limits' T_min of two_segment.yaml). Open loop, Euler steps (the drive's
# stiffness is implicit in the Euler step; docs/design-notes.md "Displacement drives"); from rest, a 1 mm
# pull of segment 1's first tendon (90 deg) and 0.5 mm of segment 2's second (-30 deg).
# rodrun statics configs/tendon/two_segment_servo.yaml --input 0.001,0,0,0,0.0005,0 gives the shape the
# run settles to.
name: tendon_two_segment_servo
model:
  kind: spatial
  N: 20
  L: 0.4
  section: {E: 5.4e+10, nu: 0.3, density: 6450.0, outer_radius: 0.0007}
  rhoA: 0.0215
  rhoI: 4.0e-7
  rhoJ: 8.0e-7
  BI: 2.0e-3   # N m^2 s: more damping than two_segment.yaml (settles within ~3 s)
  base: {position: [0.0, 0.0, 0.0], direction: [0.0, 0.0, 1.0]}
  gravity: [0.0, 0.0, 0.0]
  tendons:
    - kind: segments
      segments: [0.5, tip]
      offsets: [0.01, 0.01, 0.01]
      angles: [1.5707963267948966, -0.5235987755982988, 3.6651914291880923]  # 90, -30, 210 deg
      drive: {kind: displacement, E: 1.93e+11, area: 7.07e-8, pretension: 0.5}
controller:
  kind: open_loop
  torque: {kind: constant, level: [0.001, 0.0, 0.0, 0.0, 0.0005, 0.0]}  # pulls, m
sim: {method: euler, dt: 1.0e-4, duration: 3.0}
log: {every: 100}
