"""The recorded closed-loop sequence the MCU build runs on: the project's Python RTI flying the plant.

:func:`record` flies the project's plant with the host controller (``RtiSolver`` on HPIPM, in an
``NmpcController``) from the task's start towards its set-point for a fixed number of steps, and
keeps per step the state the controller saw and the reference; then, for the configuration built,
the input its Python RTI chose and the plan it had prepared for that step (the nodes and inputs it
linearised at; step 0 is the converged cold start), on those states: the flight's own controller,
or another horizon's fed the recorded states step by step (:func:`replay`).
The C step is run on the sequence twice: chained (its own plan from step 1 on, as a controller
runs) and from each step's recorded plan (one step's error, apart from how the plans diverge). HPIPM's
tolerance is tightened for this run (:data:`TIGHT_QP`): an interior point stops at its tolerance,
an active-set QP is exact, and the C step is compared with these inputs.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from crazympc.config import RunConfig
from crazympc.controller import NmpcController
from crazympc.errors import SolverError
from crazympc.ocp import Ocp
from crazympc.runner import build_dynamics, build_loop_plant, build_ocp, build_transcription, run_task
from crazympc.sim.closed_loop import ClosedLoopResult
from crazympc.solvers.sqp import HpipmMode, RtiSolver

#: HPIPM's settings for the recorded run: its robust preset stopped at 1e-10 on every residual, the RTI
#: steps' QP too (solver.rti_qp_tol), on the Python-driven step (solver.rti_core = false: this module
#: shifts and prepares itself, step by step). (At
#: 1e-11 it does not converge on every QP of the default run within 200 iterations, and the
#: controller then falls back to a cold IPOPT solve: not a real-time iteration.)
TIGHT_QP = {"qp_tol": 1e-10, "rti_qp_tol": 1e-10, "qp_mode": HpipmMode.ROBUST, "qp_iter_max": 200, "rti_core": False}


@dataclass(frozen=True)
class Sequence:
    """A recorded closed-loop run of the Python RTI.

    Attributes:
        x: The state the controller saw at each step, (K, 13).
        x_ref: The reference of each step, (K, 13).
        u_python: The input the Python RTI chose at each step, (K, 4) krpm.
        plans_x: The plan the Python controller had prepared for each step: nodes (K, N+1, 13)
            (entry 0, before the cold start, holds entry 1's).
        plans_u: Its inputs (K, N, 4).
        first: The first step the C step takes from a plan (step 0 is the cold start).
    """

    x: np.ndarray
    x_ref: np.ndarray
    u_python: np.ndarray
    plans_x: np.ndarray
    plans_u: np.ndarray
    first: int = 1

    @property
    def steps(self) -> int:
        return len(self.x)


def _tight_controller(cfg: RunConfig) -> tuple[NmpcController, RtiSolver, Ocp]:
    ocp = build_ocp(cfg, build_dynamics(cfg))
    nlp = build_transcription(cfg).transcribe(ocp)
    solver = RtiSolver(nlp, dataclasses.replace(cfg.solver.sqp(), **TIGHT_QP))
    return NmpcController(nlp, solver, cfg.solver.controller()), solver, ocp


def record(fly_cfg: RunConfig, cfg: RunConfig, steps: int) -> Sequence:
    """Fly ``fly_cfg`` for ``steps`` steps with the Python RTI (:data:`TIGHT_QP`), and take the inputs
    and plans of ``cfg``'s Python RTI on the recorded states: the flight's own when ``cfg`` is
    ``fly_cfg``, else ``cfg``'s controller fed the states step by step (open loop).

    Raises:
        SolverError: the closed loop ended early (it left the state box), or a step after the first
            was not one solved RTI QP (a failed QP, or the controller's cold retry).
    """
    controller, solver, ocp = _tight_controller(fly_cfg)
    plans: list[tuple[np.ndarray, np.ndarray]] = []

    def grab(res: ClosedLoopResult) -> None:  # after step k - 1: the plan prepared for step k
        plans.append((solver.qp.X.copy(), solver.qp.U.copy()))

    loop = run_task(fly_cfg, controller, build_loop_plant(fly_cfg, ocp), (ocp.x_min, ocp.x_max), grab)
    if loop.steps != steps:
        raise SolverError(f"the recorded closed loop stopped after {loop.steps} of {steps} steps ({loop.stopped})")
    _check(loop.source, loop.solves, loop.status, "the recorded run")
    x = np.asarray(loop.x_estimate, dtype=float)
    x_ref = np.tile(np.asarray(loop.x_ref, dtype=float), (steps, 1))
    u = np.asarray(loop.u, dtype=float)
    if cfg.digest() != fly_cfg.digest():
        u, plans = replay(cfg, x, x_ref)
    plans_x = np.array([plans[0][0], *(p[0] for p in plans[: steps - 1])])
    plans_u = np.array([plans[0][1], *(p[1] for p in plans[: steps - 1])])
    return Sequence(x, x_ref, u, plans_x, plans_u)


def replay(cfg: RunConfig, x: np.ndarray, x_ref: np.ndarray) -> tuple[np.ndarray, list]:
    """``cfg``'s Python RTI fed the states ``x`` step by step: its inputs and the plan it prepared
    after each step.

    Raises:
        SolverError: a step after the first was not one solved RTI QP.
    """
    controller, solver, _ = _tight_controller(cfg)
    u, plans, sources, solves, status = [], [], [], [], []
    for k in range(len(x)):
        step = controller.step(x[k], x_ref[k])
        u.append(step.u)
        plans.append((solver.qp.X.copy(), solver.qp.U.copy()))
        sources.append(step.source)
        solves.append(step.solves)
        status.append(step.solution.status)
    _check(sources, solves, status, f"the replay of the {cfg.transcription.N}-interval controller")
    return np.asarray(u), plans


def _check(sources, solves, status, what: str) -> None:
    for k in range(1, len(sources)):
        if sources[k] != "solution" or solves[k] != 1:
            raise SolverError(f"step {k} of {what} was not one solved RTI QP: {status[k]}")
