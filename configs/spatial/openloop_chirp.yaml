# Identification experiment on a spatial rod (issue 21): chirps about both bending axes of the tip link
# (1 -> 30 Hz about d1, 30 -> 1 Hz about d2: through the first two bending pairs, ~2.6 and 16 Hz, so the
# tip leaves every plane), open loop, the tip sensed in 3D at 1 kHz with 0.1 mm noise like a motion-capture
# marker. Its run.mcap (or `rodrun export RUN` with plant.x|y|z.<k>) is the data of
#   rodrun fit configs/spatial/circle.yaml RUN/run.mcap --params model.EI,model.BI,model.rhoA
name: spatial_openloop_chirp
model:                     # the paper's rod in 3D, as in configs/spatial/circle.yaml: the model to be fitted
  kind: spatial
  N: 20
  EI: 0.14
  rhoA: 0.8
  rhoI: 2.0e-5
  base: {position: [0.0, 0.0, 0.0], direction: [0.0, 0.0, 1.0], normal: [1.0, 0.0, 0.0]}
  actuators: bending       # tip d1, tip d2, mid d1, mid d2
plant: {EI: 0.12, BI: 0.004, rhoA: 0.9}   # the "robot" the fit should find (GJ, BJ, rhoJ derived from these)
observer:
  sensed_nodes: [tip]
controller:
  kind: open_loop
  torque:                  # one profile per input, in actuator order
    - {kind: chirp, f0: 1.0, f1: 30.0, duration: 2.0, amplitude: [0.03]}
    - {kind: chirp, f0: 30.0, f1: 1.0, duration: 2.0, amplitude: [0.02]}
    - {kind: constant, level: [0.0, 0.0]}
sensors: {position_noise: 1.0e-4, rate_hz: 1000}
sim: {duration: 2.0, dt: 1.0e-4}
