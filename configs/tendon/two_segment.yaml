# The two-segment tendon-driven continuum robot of Rao, Peyron, Lilge and Burgner-Kahrs, "How to model
# tendon-driven continuum robots and benchmark modelling performance", Frontiers in Robotics and AI 2021:
# a nitinol backbone (E = 54 GPa, nu = 0.3, radius 0.7 mm), two segments of 0.2 m, spacer disks every
# 20 mm, three tendons per segment on a 10 mm routing radius at 90, -30 and 210 degrees (from d1 toward
# d2). Inputs: the six tensions (N) in list order, segment 1's three (ending at 0.2 m), then segment 2's
# (ending at the tip). N = 20 links puts a routing point on every disk (h = 20 mm): the spacer-disk
# model is the robot's own. Gravity off.
# rodrun validate / statics / modes read it; with no controller, rodrun sim runs it open loop at zero inputs.
name: tendon_two_segment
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
