# Spatial robustness map (issue 21): how far may a spatial plant differ from the model before the 3D
# tracking of the paper's loop fails? The spatial circle task (configs/spatial/circle.yaml: N = 20,
# 4 follower moments at the tip and mid links, tip-only 3D sensing, sliding mode, eq. 15) with the
# plant's stiffness (EI and GJ) and density (rhoA, rhoI, rhoJ) scaled log-spaced over 0.25..4 each
# (1.2 decades, factors of 2; the model stays the paper's rod), the damping scale circle.yaml's 0.9.
# 5 x 5 = 25 points, 1 s each (metrics over [0.3, 1.0] s: 3.5 revolutions of the 5 Hz circle).
#   rodrun sweep configs/sweeps/spatial_robustness.yaml --out runs/sweeps/spatial_robustness
#   rodrun plot runs/sweeps/spatial_robustness      # tip_error_rms_heatmap.png (3D tip error), 1 mm contour
name: spatial_robustness
base: ../spatial/circle.yaml
set:
  sim.duration: 1.0            # s
  metrics.window: [0.3, 1.0]   # s
grid:
  plant.scale.stiffness: {logspace: [0.25, 4, 5]}
  plant.scale.density: {logspace: [0.25, 4, 5]}
