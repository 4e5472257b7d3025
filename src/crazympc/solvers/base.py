"""What every solver backend returns, and the protocol they share."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from crazympc.transcription.base import Nlp, VectorLayout


@dataclass(frozen=True)
class PlanOnly:
    """What stands for the NLP of a solution that is a plan only (a controller that solves no
    transcribed NLP of its own): the layout of its ``x`` and ``u`` blocks."""

    w_layout: VectorLayout


@dataclass(frozen=True)
class NlpSolution:
    """One solve of a transcribed NLP (or, see :func:`plan_solution`, a plan without one).

    Attributes:
        nlp: The problem solved (:class:`PlanOnly` for a plan without an NLP).
        w, lam_w, lam_g: Primal solution and the multipliers of the variable bounds and of g.
        cost: Optimal cost.
        success: True when the backend reports convergence; a solution with ``success`` False is
            never to be applied.
        status: The backend's status text.
        iterations: Iterations taken.
        t_solver: Time spent inside the solver as the solver reports it, s.
        t_wall: Wall time of the whole call seen from Python, s.
        max_violation: Largest violation of the bounds and constraints at ``w``.
        qp_iterations: Inner QP iterations (structured SQP and RTI backends), else 0.
        defect: Largest dynamics gap at the point the last QP was linearised at (SQP and RTI
            backends; NaN for the others).
    """

    nlp: Nlp | PlanOnly
    w: np.ndarray
    lam_w: np.ndarray
    lam_g: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int
    t_solver: float
    t_wall: float
    max_violation: float
    qp_iterations: int = 0
    defect: float = float("nan")

    def get(self, name: str) -> np.ndarray:
        """A named block of the primal solution, stacked by stage (see :class:`VectorLayout`)."""
        return self.nlp.w_layout.get(self.w, name)

    @property
    def x(self) -> np.ndarray:
        """Node states, (N+1, 13)."""
        return self.get("x")

    @property
    def u(self) -> np.ndarray:
        """Inputs, (N, 4)."""
        return self.get("u")

    @property
    def xc(self) -> np.ndarray | None:
        """States at the collocation points, (N, d, 13), or ``None`` for shooting."""
        if "xc" not in self.nlp.w_layout.names():
            return None
        return np.transpose(self.get("xc"), (0, 2, 1))

    @property
    def slack(self) -> np.ndarray | None:
        """Slacks of the soft state bounds (stages, n_bounded), or ``None`` for hard bounds."""
        return self.get("s") if "s" in self.nlp.w_layout.names() else None


def plan_solution(
    x: np.ndarray,
    u: np.ndarray,
    success: bool,
    status: str,
    iterations: int,
    t_solver: float,
    t_wall: float,
    max_violation: float = float("nan"),
    qp_iterations: int = 0,
    defect: float = float("nan"),
    *,
    nlp: Nlp | None = None,
    xc: np.ndarray | None = None,
    cost: float = float("nan"),
) -> NlpSolution:
    """The :class:`NlpSolution` of a controller that computes a plan its own way (the report's Opti
    method, a PID tick): no multipliers (zeros).

    Args:
        x: Planned states, (n_nodes, nx).
        u: Planned inputs, (n_intervals, nu).
        nlp: The project's NLP of the same problem: the plan is laid out in its decision vector
            (``x``, ``u`` and, for collocation, ``xc`` (N, nx, d)); without one, in a layout of the
            plan's own ``x`` and ``u`` blocks.
    """
    x, u = np.atleast_2d(np.asarray(x, dtype=float)), np.atleast_2d(np.asarray(u, dtype=float))
    if nlp is None:
        lay = VectorLayout()
        for k in range(max(len(x), len(u))):
            if k < len(x):
                lay.add("x", k, x.shape[1])
            if k < len(u):
                lay.add("u", k, u.shape[1])
        owner: Nlp | PlanOnly = PlanOnly(lay)
        n_g = 0
    else:
        lay, owner, n_g = nlp.w_layout, nlp, nlp.g_layout.size
    w = np.zeros(lay.size)
    lay.set(w, "x", x)
    lay.set(w, "u", u)
    if xc is not None:
        lay.set(w, "xc", xc)
    return NlpSolution(
        nlp=owner,
        w=w,
        lam_w=np.zeros(lay.size),
        lam_g=np.zeros(n_g),
        cost=cost,
        success=success,
        status=status,
        iterations=iterations,
        t_solver=t_solver,
        t_wall=t_wall,
        max_violation=max_violation,
        qp_iterations=qp_iterations,
        defect=defect,
    )


class NlpSolver(Protocol):
    """A backend built once for one NLP and called once per control step."""

    name: str

    def solve(
        self,
        p: np.ndarray,
        w0: np.ndarray,
        lam_w0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
    ) -> NlpSolution: ...


def call_nlpsol(
    solver: ca.Function,
    nlp: Nlp,
    violation: ViolationMeter,
    args: dict,
    accept: Callable[[str], bool] = lambda status: True,
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    to_caller: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
) -> NlpSolution:
    """Call a CasADi ``nlpsol`` function once and wrap its output (shared by IPOPT and FATROP).

    Args:
        solver: The nlpsol function.
        nlp: Its NLP (the caller's: the solution is reported in its layout).
        violation: Measures the violation of the returned point.
        args: ``x0``, ``p`` and optional multiplier guesses; the bounds are added here.
        accept: Whether a status the solver reports as success is accepted.
        bounds: ``(lbw, ubw, lbg, ubg)`` of the problem the solver was built for, when it is not
            ``nlp`` itself (FATROP's lifted form), with ``to_caller`` mapping its ``(w, lam_w,
            lam_g)`` back to ``nlp``'s layout.
    """
    lbw, ubw, lbg, ubg = bounds if bounds is not None else (nlp.lbw, nlp.ubw, nlp.lbg, nlp.ubg)
    t0 = time.perf_counter()
    out = solver(lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, **args)
    t_wall = time.perf_counter() - t0
    st = solver.stats()
    w, lam_w, lam_g = (np.asarray(out[k]).ravel() for k in ("x", "lam_x", "lam_g"))
    if to_caller is not None:
        w, lam_w, lam_g = to_caller(w, lam_w, lam_g)
    status = str(st.get("return_status", st.get("unified_return_status", "")))
    finite = bool(np.isfinite(w).all())
    return NlpSolution(
        nlp=nlp,
        w=w,
        lam_w=lam_w,
        lam_g=lam_g,
        cost=float(out["f"]),
        success=bool(st["success"]) and accept(status) and finite,
        status=status if finite else f"{status} (non-finite solution)",
        iterations=int(st.get("iter_count", -1)),
        t_solver=float(st.get("t_wall_total", t_wall)),
        t_wall=t_wall,
        max_violation=violation(w, args["p"]) if finite else float("inf"),
    )


class ViolationMeter:
    """Evaluates the largest bound and constraint violation of a primal point."""

    def __init__(self, nlp: Nlp):
        self._g = ca.Function("g", [nlp.w, nlp.p], [nlp.g])
        self._nlp = nlp

    def __call__(self, w: np.ndarray, p: np.ndarray) -> float:
        nlp = self._nlp
        g = np.asarray(self._g(w, p)).ravel()
        viol = [
            np.maximum(nlp.lbw - w, 0.0),
            np.maximum(w - nlp.ubw, 0.0),
            np.maximum(nlp.lbg - g, 0.0),
            np.maximum(g - nlp.ubg, 0.0),
        ]
        finite = np.concatenate(viol)
        return float(np.nan_to_num(finite, nan=np.inf).max(initial=0.0))
