# Zoom on the sliding-mode controller's stiff-side boundary in configs/sweeps/robustness.yaml
# (between stiffness x1 and x1.78 the coarse map goes from tracking to diverging).
# 9 x 5 = 45 points, SMC only.
#   rodrun sweep configs/sweeps/robustness_zoom.yaml --out runs/sweeps/robustness_zoom
#   rodrun plot runs/sweeps/robustness_zoom
name: robustness_zoom
base: ../circle.yaml
set: {sim.duration: 1.0}
grid:
  plant.scale.stiffness: {linspace: [1.0, 1.8, 9]}
  plant.scale.density: {logspace: [0.3, 3.0, 5]}
