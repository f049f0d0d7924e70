# Robustness map: how far may the plant differ from the model before tracking fails?
# The paper's circle task (configs/circle.yaml) with the plant's stiffness and density scaled
# over two decades each (log-spaced; the model stays the paper's rod), sliding mode (eq. 15)
# against PD (eq. 14, kp = 1600 1/s^2, kd = 80 1/s: its defaults). The damping scale stays
# circle.yaml's 0.9. 9 x 9 x 2 = 162 points.
#   rodrun sweep configs/sweeps/robustness.yaml --out runs/sweeps/robustness
#   rodrun plot runs/sweeps/robustness              # tip_error_rms_heatmap.png, 1 mm contour
name: robustness
base: ../circle.yaml
set:
  sim.duration: 1.0            # s: metrics over [0.3, 1.0] s, 3.5 revolutions of the 5 Hz circle
grid:
  plant.scale.stiffness: {logspace: [0.1, 10, 9]}
  plant.scale.density: {logspace: [0.1, 10, 9]}
  controller.outer.kind: [sliding_mode, pd]
