"""The NMPC controller: build once, solve for the measured state every step.

Each step solves the NLP with the measured state as x0, warm-started from the previous solution
shifted by one stage (primal and dual). A failed solve is retried once from a cold guess; a solve
that still fails is reported and never applied: the controller falls back to the next input of the
last successful plan, and to the hover input once that plan is used up.

With the ``rti`` backend's C core (``solver.rti_core``, the default) a warm step is one call into
compiled code, which does the shift and the next preparation itself
(:class:`~crazympc.solvers.rti_core.RtiCore`); the controller keeps the cold start, the fallbacks and
the statuses, which are the same on both paths.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np

from crazympc.solvers.base import NlpSolution, NlpSolver
from crazympc.transcription.base import Nlp


class InputSource(StrEnum):
    """Where the applied input of a step came from."""

    SOLUTION = "solution"
    PREVIOUS_PLAN = "previous_plan"
    HOVER = "hover"


@dataclass(frozen=True)
class ControllerOptions:
    """Controller settings.

    Attributes:
        warm_start: Start each solve from the shifted previous primal-dual solution.
        retry_cold: After a failed warm-started solve, solve once more from a cold guess.
    """

    warm_start: bool = True
    retry_cold: bool = True


@dataclass(frozen=True)
class ControlStep:
    """The outcome of one controller step.

    Attributes:
        u: Input to apply (4,).
        source: Where ``u`` came from.
        solution: The last solve of the step (possibly failed).
        solves: Number of solver calls made (2 after a cold retry).
        t_solver: Solver-internal time of all calls, s.
        t_wall: Wall time of the step in Python until the input was known (the latency), s. (The
            ``rti`` C core returns the input and prepares the next step in one call: its
            ``t_wall`` is the step's wall time minus that preparation, timed inside the call.)
        t_prepare: Time of the preparation for the next step done after the input was known
            (real-time iteration's linearisation at the shifted solution), s; 0 for other backends.
    """

    u: np.ndarray
    source: InputSource
    solution: NlpSolution
    solves: int
    t_solver: float
    t_wall: float
    t_prepare: float = 0.0

    @property
    def success(self) -> bool:
        return self.source is InputSource.SOLUTION


class Controller(Protocol):
    """What the closed loop drives: :class:`NmpcController`, and the baselines of
    :mod:`crazympc.baselines` (a controller without ``h`` is read through ``nlp.h``)."""

    @property
    def h(self) -> float:
        """Control period, s: each step's input is held this long."""
        ...

    def reset(self) -> None:
        """Forget everything learnt from earlier steps (warm starts, plans, integrators)."""
        ...

    def step(self, x: np.ndarray, x_ref: np.ndarray) -> ControlStep:
        """The input to apply now for the measured state ``x`` (13,) and the reference (13,)."""
        ...


class NmpcController:
    """Receding-horizon controller around one NLP and one solver backend."""

    def __init__(self, nlp: Nlp, solver: NlpSolver, options: ControllerOptions | None = None):
        self.nlp = nlp
        self.solver = solver
        self.options = options or ControllerOptions()
        self._u_hover = nlp.ocp.dynamics.hover_input()
        #: The rti backend's C core (:class:`~crazympc.solvers.rti_core.RtiCore`), when the solver
        #: has one: it holds the warm start itself, and prepares the next step inside its call.
        self._core = getattr(solver, "core", None)
        self.reset()

    @property
    def h(self) -> float:
        """Control period, s (the NLP's interval length)."""
        return self.nlp.h

    def reset(self) -> None:
        """Forget the warm start and the last plan."""
        self._guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self._start_core = False  # a converged solve the C core is to start from
        if self._core is not None:
            self._core.reset()

    def solve(self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> NlpSolution:
        """Solve the NLP once for ``x0`` and the references, warm-started when possible.

        Raises:
            ConfigError: a non-finite or wrongly shaped state or reference.
        """
        p = self.nlp.parameters(x0, x_ref, u_ref)
        sol = self._solve(p, np.asarray(x0, dtype=float))[0]
        if self._core is not None:  # the C core starts from a converged solve at once
            self._prepare(p)
        return sol

    def step(self, x: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> ControlStep:
        """One NMPC step for the measured state ``x``: the input to apply now.

        Raises:
            ConfigError: a non-finite or wrongly shaped state or reference.
        """
        t0 = time.perf_counter()
        p = self.nlp.parameters(x, x_ref, u_ref)
        sol, solves, t_solver, t_prepared = self._solve(p, np.asarray(x, dtype=float))
        if sol.success and not np.isfinite(sol.u).all():  # a solver that "succeeded" with NaN or inf
            sol = dataclasses.replace(sol, success=False, status=f"{sol.status} (non-finite input: not applied)")
            self._guess, self._start_core = None, False
        u, source = self._input(sol)
        # the latency: a C-core step prepared the next QP inside its call, after writing the input
        t_wall = time.perf_counter() - t0 - t_prepared
        t_prepare = t_prepared + self._prepare(p)
        return ControlStep(u, source, sol, solves, t_solver, t_wall, t_prepare)

    def _input(self, sol: NlpSolution) -> tuple[np.ndarray, InputSource]:
        """The input to apply for a step's solution: its first input when it succeeded, else the
        last successful plan's next input, else hover."""
        if sol.success:
            self._plan, self._plan_age = sol.u, 0
            u, source = sol.u[0].copy(), InputSource.SOLUTION
        else:
            self._plan_age += 1
            if self._plan is not None and self._plan_age < len(self._plan):
                u, source = self._plan[self._plan_age].copy(), InputSource.PREVIOUS_PLAN
            else:
                u, source = self._u_hover.copy(), InputSource.HOVER
        return u, source

    def _prepare(self, p: np.ndarray) -> float:
        """After the input is known: the real-time iteration's preparation for the next step, at
        the shifted solution (the C core: started from a converged solve). Returns its time, s."""
        if not self.options.warm_start:
            return 0.0
        if self._core is not None:
            if not self._start_core:
                return 0.0
            self._start_core = False
            return self._core.start(p)
        prepare = getattr(self.solver, "prepare", None)
        if prepare is None or self._guess is None:
            return 0.0
        return prepare(self._guess[0], p, lam_g=self._guess[2])

    def _solve(self, p: np.ndarray, x0: np.ndarray) -> tuple[NlpSolution, int, float, float]:
        """The step's solve(s): (solution, solver calls, solver time, s, and the time of a
        preparation for the next step done inside the solve, s: the C core's)."""
        nlp, core = self.nlp, self._core
        if core is not None and self.options.warm_start and core.prepared:
            sol = core.step(p)  # feedback, input, shift and the next preparation in one C call
            if sol.success or not self.options.retry_cold:
                return sol, 1, sol.t_solver, core.t_prepare
            solves, t_solver = 1, sol.t_solver
        elif core is None and self.options.warm_start and self._guess is not None:
            w0, lam_w0, lam_g0 = self._guess
            w0[nlp.w_layout.index("x")[0]] = x0  # the shifted guess starts at the measured state
            sol = self.solver.solve(p, w0, lam_w0, lam_g0)
            solves, t_solver = 1, sol.t_solver
            if sol.success or not self.options.retry_cold:
                self._remember(sol)
                return sol, solves, t_solver, 0.0
        else:
            solves, t_solver = 0, 0.0
        sol = self.solver.solve(p, nlp.initial_guess(x0))
        self._remember(sol)
        return sol, solves + 1, t_solver + sol.t_solver, 0.0

    def _remember(self, sol: NlpSolution) -> None:
        """Keep a successful solution as the next step's warm start (shifted by one stage; the C
        core shifts it itself, when started from it)."""
        if not sol.success:
            self._guess, self._start_core = None, False
            return
        if self._core is not None:
            self._start_core = True
            return
        lay = self.nlp
        self._guess = (lay.w_layout.shift(sol.w), lay.w_layout.shift(sol.lam_w), lay.g_layout.shift(sol.lam_g))
