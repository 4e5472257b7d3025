"""Baselines to compare the NMPC with, on the same tasks and plants.

* :mod:`~crazympc.baselines.pid`: the Crazyflie firmware's cascaded PID position controller with
  its default gains, on the emulated attitude/rate PID, mixer and thrust map of
  :mod:`crazympc.firmware.firmware` (2 ms control period).
* :mod:`~crazympc.baselines.linear_mpc`: a linear MPC around hover, the project's OCP on the
  exact discretisation of the linearised dynamics, one QP per step by OSQP through CasADi.
* :mod:`~crazympc.baselines.run` (a higher layer, not imported here): either one on the task of a
  :class:`~crazympc.config.RunConfig` (``from crazympc.baselines.run import simulate_baseline``).
"""

from crazympc.baselines.linear_mpc import (
    HoverLinearisation,
    LinearShooting,
    QpOptions,
    QpPlugin,
    QpSolver,
    build_linear_mpc,
    linearise_at_hover,
)
from crazympc.baselines.pid import PidBaseline, PidOptions, PositionPid

__all__ = [
    "HoverLinearisation",
    "LinearShooting",
    "PidBaseline",
    "PidOptions",
    "PositionPid",
    "QpOptions",
    "QpPlugin",
    "QpSolver",
    "build_linear_mpc",
    "linearise_at_hover",
]
