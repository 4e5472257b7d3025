"""A baseline on a task of a :class:`~crazympc.config.RunConfig`, like :func:`crazympc.runner.simulate`.

The configuration supplies the task (start, target or path, tolerance, stopping rule, abort margin), the
controller's parameter set and input model, the plant (its parameter set, step and integrator),
and, for the linear MPC, the OCP (weights, box, rate bound, soft constraints, cost scaling), the
grid (``transcription.N``, ``transcription.h``) and ``solver.warm_start`` / ``solver.retry_cold``.
The method, the transcription scheme and the NMPC backend settings are not used.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from crazympc import runner
from crazympc.baselines.linear_mpc import QpOptions, build_linear_mpc
from crazympc.baselines.pid import PidBaseline, PidOptions
from crazympc.config import RunConfig
from crazympc.controller import Controller
from crazympc.errors import ConfigError
from crazympc.sim.closed_loop import ClosedLoopResult


class Baseline(StrEnum):
    """The baselines, by name."""

    PID = "pid"  # the Crazyflie firmware's PID position controller, default gains
    LMPC = "lmpc"  # linear MPC around hover, QP by OSQP


@dataclass
class BaselineRunResult(runner.RunResult):
    """A baseline's closed-loop run: a :class:`~crazympc.runner.RunResult` that says which baseline.

    Attributes:
        baseline: Which baseline ran.
        solver_name: ``firmware-pid`` or ``qpsol-<plugin>``.
    """

    baseline: Baseline = Baseline.PID
    solver_name: str = ""

    def summary(self) -> dict:
        """The headline numbers, as :meth:`RunResult.summary`; ``method`` is the baseline's name and
        ``backend`` its solver (the NMPC's method and backend settings were not used)."""
        out = super().summary()
        out["method"] = self.baseline.value
        out["backend"] = self.solver_name
        out["control_period_s"] = self.loop.h
        return out


def build_baseline(
    cfg: RunConfig,
    baseline: Baseline | str,
    pid: PidOptions | None = None,
    qp: QpOptions | None = None,
) -> tuple[Controller, str]:
    """The controller of a baseline for ``cfg`` and a description of it.

    Raises:
        ConfigError: unknown baseline, or invalid options.
        SolverError: the QP solver cannot be built.
    """
    which = _baseline(baseline)
    dynamics = runner.build_dynamics(cfg)
    if which is Baseline.PID:
        ctrl = PidBaseline(dynamics, pid)
        desc = "Crazyflie firmware PID: position/velocity 100 Hz, attitude/rate 500 Hz, default gains"
        return ctrl, desc
    ocp = runner.build_ocp(cfg, dynamics)
    nmpc = build_linear_mpc(ocp, cfg.transcription.N, cfg.transcription.h, qp, cfg.solver.controller())
    return nmpc, nmpc.nlp.description


def simulate_baseline(
    cfg: RunConfig,
    baseline: Baseline | str,
    on_step: Callable[[ClosedLoopResult], None] | None = None,
    pid: PidOptions | None = None,
    qp: QpOptions | None = None,
) -> BaselineRunResult:
    """Run a baseline on the task of ``cfg``, on the plant of ``cfg``, with the abort box of its OCP.

    Args:
        cfg: The run configuration (see the module docstring for what is used).
        baseline: ``"pid"`` or ``"lmpc"``.
        on_step: Called after every step with the result so far.
        pid: Gains and limits of the PID baseline (firmware defaults).
        qp: QP solver settings of the linear MPC (OSQP, eps 1e-5).

    Raises:
        ConfigError: unknown baseline, invalid options, or a plant step that does not divide the
            control period (the PID's is 2 ms).
        SolverError: the QP solver cannot be built.
    """
    which = _baseline(baseline)
    t0 = time.perf_counter()
    controller, description = build_baseline(cfg, which, pid, qp)
    plant = runner.build_plant(cfg)
    ocp = runner.build_ocp(cfg, runner.build_dynamics(cfg))
    build_time = time.perf_counter() - t0
    loop = runner.run_task(cfg, controller, plant, (ocp.x_min, ocp.x_max), on_step)
    nlp = getattr(controller, "nlp", None)
    solver = getattr(controller, "solver", None)
    return BaselineRunResult(
        config=cfg,
        nlp_description=description,
        n_variables=0 if nlp is None else nlp.w.numel(),
        n_constraints=0 if nlp is None else nlp.g.numel(),
        build_time=build_time,
        loop=loop,
        x_min=ocp.x_min,
        x_max=ocp.x_max,
        baseline=which,
        solver_name=getattr(solver, "name", None) or getattr(controller, "name", which.value),
    )


def _baseline(value: Baseline | str) -> Baseline:
    try:
        return Baseline(value)
    except ValueError:
        raise ConfigError(f"baseline = {value!r} is unknown; allowed: {[b.value for b in Baseline]}") from None
