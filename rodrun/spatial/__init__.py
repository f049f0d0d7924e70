"""The spatial (3D) discrete Kirchhoff rod of issue 19: model (constants, KKT solve), integrators, statics, modes.

rodrun.spatial.kernels and rodrun.spatial.steps hold the compiled arithmetic (the one implementation);
the other modules shape arguments and results.
"""
