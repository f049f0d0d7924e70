# The edges of the robustness map (configs/sweeps/robustness.yaml, robustness_zoom.yaml), each cell
# run three times: at its value and with the plant stiffness 1 ulp lower and 1 ulp higher
# (`perturb`). The summary's `sensitive` column and the report name the cells whose outcome
# (tracks within 1 mm / misses / diverges) or S-shape branch changes under that round-off-sized
# change: what the map shows there is not a property of the plant. SMC, 1 s runs.
#   the soft corner: stiffness at the coarse map's exact grid value 10**-0.5 = 0.31622776601683794
#   (numpy's geomspace) and typed as 0.316, at densities 0.316, 0.562 and 1.0;
#   the stiff edge at density 1: stiffness 1.45 .. 1.57.
# 13 cells x 3 = 39 points (~1 min on one core with --no-logs).
#   rodrun sweep configs/sweeps/robustness_edges.yaml --no-logs -j 1 --out runs/sweeps/robustness_edges
name: robustness_edges
base: ../circle.yaml
set: {sim.duration: 1.0}
zip:
  plant.scale.stiffness: [0.31622776601683794, 0.31622776601683794, 0.31622776601683794, 0.316, 0.316, 0.316,
                          1.45, 1.49, 1.5, 1.51, 1.52, 1.56, 1.57]
  plant.scale.density: [0.31622776601683794, 0.5623413251903491, 1.0, 0.316, 0.562, 1.0,
                        1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
perturb: {fields: [plant.scale.stiffness], ulps: [-1, 1]}
