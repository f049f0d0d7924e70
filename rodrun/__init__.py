"""rodrun: task-space control experiments on discrete Kirchhoff rod models.

Implements "Task-Space Control of Continuum Robots using Underactuated
Discrete Rod Models" (equation numbers are that paper's): planar rod in maximal
coordinates (eqs. 5-11), IO feedback linearization (eqs. 12-13), PD and
sliding-mode outer loops (eqs. 14-15), and a force-based observer (eq. 16).
"""

__version__ = "0.1.0"
