# A spatial rod's rod sections only (issue 19): a hollow nylon-like tube clamped pointing up (+z),
# under gravity, a sideways tip force and a twisting tip moment. `rodrun statics` and `rodrun modes`
# read it; `rodrun sim` refuses it (the spatial closed loop is not available yet).
name: spatial_statics_example
model:
  kind: spatial
  N: 40
  L: 0.3
  BI: 2.0e-5  # N m^2 s: ~0.5 % damping in the first bending pair
  section: {E: 2.0e9, nu: 0.4, density: 1150.0, outer_radius: 0.004, inner_radius: 0.003}
  base: {position: [0.0, 0.0, 0.0], direction: [0.0, 0.0, 1.0]}
  gravity: [0.0, 0.0, -9.81]
plant:
  scale: {stiffness: 0.9, density: 1.1}  # the paper's mismatch: the plant is softer and heavier
loads:
  - {at: tip, force: [1.5, 0.0, 0.0], moment: [0.0, 0.0, 0.05]}
  - {at: mid, force: [0.0, -0.2, 0.0]}
