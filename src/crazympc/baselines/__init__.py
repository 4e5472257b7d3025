"""Baselines to compare the NMPC with, on the same tasks and plants.

* :mod:`~crazympc.baselines.pid`: the Crazyflie firmware's cascaded PID position controller with
  its default gains, on the emulated attitude/rate PID, mixer and thrust map of
  :mod:`crazympc.firmware.firmware` (2 ms control period).
* :mod:`~crazympc.baselines.linear_mpc`: a linear MPC around hover, the project's OCP on the
  exact discretisation of the linearised dynamics, one QP per step by OSQP through CasADi.
* :func:`simulate_baseline`: either one on the task of a :class:`~crazympc.config.RunConfig`.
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
from crazympc.baselines.run import Baseline, BaselineRunResult, build_baseline, simulate_baseline

__all__ = [
    "Baseline",
    "BaselineRunResult",
    "HoverLinearisation",
    "LinearShooting",
    "PidBaseline",
    "PidOptions",
    "PositionPid",
    "QpOptions",
    "QpPlugin",
    "QpSolver",
    "build_baseline",
    "build_linear_mpc",
    "linearise_at_hover",
    "simulate_baseline",
]
