"""Baselines to compare the NMPC with, on the same tasks and plants.

* :mod:`~crazympc.baselines.pid`: the Crazyflie firmware's cascaded PID position controller with
  its default gains, on the emulated attitude/rate PID, mixer and thrust map of
  :mod:`crazympc.firmware.firmware` (2 ms control period).
* :mod:`~crazympc.baselines.linear_mpc`: a linear MPC around hover, the project's OCP on the
  exact discretisation of the linearised dynamics, one QP per step by OSQP through CasADi.
* :mod:`~crazympc.baselines.report_method`: the report's own method, as its authors ran it
  (:class:`AuthorsMethod`: SX ``nlpsol``, bounds in lbx/ubx, unshifted warm start) and in the
  ``Opti``/MX form (:class:`OptiReportMethod`); :func:`build_report_method` builds either.
* :mod:`~crazympc.baselines.run` (a higher layer, not imported here): either one on the task of a
  :class:`~crazympc.config.RunConfig` (``from crazympc.baselines.run import simulate_baseline``).
"""

from crazympc.baselines.authors_method import AuthorsMethod, AuthorsNlp, authors_nlp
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
from crazympc.baselines.report_method import OptiReportMethod, ReportForm, build_report_method

__all__ = [
    "AuthorsMethod",
    "AuthorsNlp",
    "HoverLinearisation",
    "LinearShooting",
    "OptiReportMethod",
    "PidBaseline",
    "PidOptions",
    "PositionPid",
    "QpOptions",
    "QpPlugin",
    "QpSolver",
    "ReportForm",
    "authors_nlp",
    "build_linear_mpc",
    "build_report_method",
    "linearise_at_hover",
]
