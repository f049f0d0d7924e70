# Control-rate study: tip error against the zero-order-hold control rate, 500 Hz .. 20 kHz,
# sliding mode against PD, on the paper's circle task (10 % mismatch). A control period must be
# a whole number of plant steps: at dt = 1e-4 s that allows 500, 1000, 2000, 2500, 5000 and
# 10000 Hz; the 20 kHz point integrates the plant at dt = 5e-5 s (ROS2's own error at
# dt = 1e-4 s is ~4e-7 m, far below the tracking errors compared here). 2 x 7 = 14 points.
#   rodrun sweep configs/sweeps/control_rate.yaml --out runs/sweeps/control_rate
#   rodrun plot runs/sweeps/control_rate            # tip_error_rms_lines.png, one line per kind
name: control_rate
base: ../circle.yaml
set:
  sim.duration: 1.0
grid:
  controller.outer.kind: [sliding_mode, pd]
zip:
  controller.rate_hz: [500, 1000, 2000, 2500, 5000, 10000, 20000]
  sim.dt: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 5.0e-5]
