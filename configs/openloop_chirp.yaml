# Identification experiment (issue 14): a 1 -> 30 Hz chirp on the tip actuator through the first two
# modes of the paper's rod (`rodrun modes configs/openloop_chirp.yaml`: about 2.6 and 16 Hz for this
# plant), open loop, the tip sensed at 1 kHz with 0.1 mm noise like a motion-capture marker. Its run.mcap
# is the data of `rodrun fit configs/circle.yaml RUN/run.mcap --params model.EI,model.BI,model.rhoA`.
name: openloop_chirp
model:                   # Table I defaults: the model to be fitted
  N: 20
  actuators: [tip, mid]
plant: {EI: 0.12, BI: 0.004, rhoA: 0.9}   # the "robot" the fit should find
observer:
  sensed_nodes: [tip]    # still runs: how well tip sensing rebuilds the shape without feedback
controller:
  kind: open_loop
  torque: {kind: chirp, f0: 1.0, f1: 30.0, duration: 2.0, amplitude: [0.03, 0.0], method: linear}
sensors: {position_noise: 1.0e-4, rate_hz: 1000}
sim: {duration: 2.0, dt: 1.0e-4}
