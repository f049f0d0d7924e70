# Sensor-noise Monte Carlo: 5 noise levels x 20 seeds (seeds 0..19 of the base), sliding mode at
# 5 kHz with zero-order hold (configs/noisy_sampled.yaml). Position and velocity noise scale
# together (std per channel; the base is 0.1 mm and 5 mm/s). 100 points.
#   rodrun sweep configs/sweeps/sensor_noise.yaml --out runs/sweeps/sensor_noise
#   rodrun plot runs/sweeps/sensor_noise            # tip_error_rms_box.png (and _lines.png)
name: sensor_noise
base: ../noisy_sampled.yaml
set:
  sim.duration: 1.0
zip:
  sensors.position_noise: [0.0, 3.0e-5, 1.0e-4, 3.0e-4, 1.0e-3]   # m
  sensors.velocity_noise: [0.0, 1.5e-3, 5.0e-3, 1.5e-2, 5.0e-2]   # m/s
repeats: 20
