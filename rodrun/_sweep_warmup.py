"""Imported once by the forkserver of ``rodrun sweep``'s local pool (see rodrun.sweep_executors.run_pool).

Running a 10-step simulation here loads the compiled kernels (numba's on-disk cache) into the
forkserver before the workers are forked from it, so every worker starts warm instead of each
loading them again on its first point. Nothing else imports this module.
"""

from .sweep_executors import warm_up

warm_up()
