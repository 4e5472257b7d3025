"""IPOPT through CasADi: the reference backend.

The NLP is SX (every dynamics call inlined and expanded), the solver is created once, and each call
passes the parameters, a primal guess and, when given, multipliers. Two instances share the NLP and
its derivative functions: a cold one (IPOPT's default initialisation) and a warm one
(``warm_start_init_point``), so that a shifted primal-dual guess is used as such.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.solvers.base import NlpSolution, ViolationMeter, call_nlpsol
from crazympc.transcription.base import Nlp


@dataclass(frozen=True)
class IpoptOptions:
    """IPOPT settings.

    Attributes:
        tol: Convergence tolerance (IPOPT ``tol``).
        max_iter: Iteration limit.
        acceptable: Accept IPOPT's "solved to acceptable level" as success.
        print_level: IPOPT output level, 0 = silent.
        warm_bound_push: ``warm_start_bound_push`` / ``warm_start_mult_bound_push`` of warm solves.
        mu_init_warm: Initial barrier parameter of warm solves.
    """

    tol: float = 1e-6
    max_iter: int = 200
    acceptable: bool = True
    print_level: int = 0
    warm_bound_push: float = 1e-6
    mu_init_warm: float = 1e-4


class IpoptSolver:
    """IPOPT for one transcribed NLP."""

    name = "ipopt"

    def __init__(self, nlp: Nlp, options: IpoptOptions | None = None):
        self.nlp = nlp
        self.options = opts = options or IpoptOptions()
        problem = {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g}
        base = {
            "print_time": False,
            "record_time": True,
            "ipopt.print_level": opts.print_level,
            "ipopt.sb": "yes",
            "ipopt.tol": opts.tol,
            "ipopt.max_iter": opts.max_iter,
        }
        warm = dict(base)
        warm.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": opts.warm_bound_push,
                "ipopt.warm_start_mult_bound_push": opts.warm_bound_push,
                "ipopt.warm_start_slack_bound_push": opts.warm_bound_push,
                "ipopt.mu_init": opts.mu_init_warm,
            }
        )
        self._cold = ca.nlpsol("ipopt_cold", "ipopt", problem, base)
        # The warm instance takes the cold one's derivative functions rather than deriving them again
        # (the Hessian of the Lagrangian is most of an instance's construction: 0.6 s of 0.7 s for the
        # N = 20 shooting NLP); the same functions, so the same iterates bit for bit.
        derivatives = {k: self._cold.get_function(f"nlp_{k}") for k in ("hess_l", "jac_g", "grad_f")}
        warm.update({"hess_lag": derivatives["hess_l"], "jac_g": derivatives["jac_g"], "grad_f": derivatives["grad_f"]})
        self._warm = ca.nlpsol("ipopt_warm", "ipopt", problem, warm)
        self._violation = ViolationMeter(nlp)

    def solve(
        self,
        p: np.ndarray,
        w0: np.ndarray,
        lam_w0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
    ) -> NlpSolution:
        args = {"x0": w0, "p": p}
        solver = self._cold
        if lam_w0 is not None and lam_g0 is not None:
            solver = self._warm
            args.update(lam_x0=lam_w0, lam_g0=lam_g0)
        acceptable = self.options.acceptable
        return call_nlpsol(solver, self.nlp, self._violation, args, lambda st: acceptable or st == "Solve_Succeeded")
