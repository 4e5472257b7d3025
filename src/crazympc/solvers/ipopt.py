"""IPOPT through CasADi: the reference backend.

The NLP is SX (every dynamics call inlined and expanded), the solver is created once, and each call
passes the parameters, a primal guess and, when given, multipliers. Two instances share the NLP and
its derivative functions: a cold one (IPOPT's default initialisation) and a warm one
(``warm_start_init_point``), so that a shifted primal-dual guess is used as such. The derivative
functions are derived once per NLP in a process (:data:`_DERIVATIVES`).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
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


#: The derivative functions IPOPT builds for an NLP (the Hessian of the Lagrangian, the constraint
#: Jacobian, the cost gradient), by the NLP: the SHA-256 of its serialised expression graph (f and g
#: of w and p: about 25 ms for the N = 20 shooting NLP, whose derivatives take 0.4 s). An NLP built
#: again in this process (a study's experiments, a benchmark's controllers, the RTI's cold start)
#: takes them instead of deriving them again; they are the same functions, so the iterates are the
#: same bit for bit. The last few NLPs are kept.
_DERIVATIVES: OrderedDict[str, dict[str, ca.Function]] = OrderedDict()
_DERIVATIVES_KEPT = 8
_DERIVATIVE_NAMES = {"hess_lag": "nlp_hess_l", "jac_g": "nlp_jac_g", "grad_f": "nlp_grad_f"}
_DERIVATIVES_LOCK = threading.Lock()  # solvers are built in worker threads too (the flight's)


def clear_derivatives() -> None:
    """Forget the derivative functions kept for NLPs built before (a cold build measures their cost)."""
    with _DERIVATIVES_LOCK:
        _DERIVATIVES.clear()


def _nlp_key(problem: dict[str, ca.SX]) -> str:
    graph = ca.Function("nlp", [problem["x"], problem["p"]], [problem["f"], problem["g"]])
    return hashlib.sha256(graph.serialize().encode()).hexdigest()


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
        # Both instances take one set of derivative functions (_DERIVATIVES): the cold one derives
        # them unless this NLP was built before in this process, the warm one never does.
        key = _nlp_key(problem)
        with _DERIVATIVES_LOCK:
            derivatives = _DERIVATIVES.get(key)
            if derivatives is not None:
                _DERIVATIVES.move_to_end(key)
        if derivatives is None:
            self._cold = ca.nlpsol("ipopt_cold", "ipopt", problem, base)
            derivatives = {opt: self._cold.get_function(name) for opt, name in _DERIVATIVE_NAMES.items()}
            with _DERIVATIVES_LOCK:
                _DERIVATIVES[key] = derivatives
                while len(_DERIVATIVES) > _DERIVATIVES_KEPT:
                    _DERIVATIVES.popitem(last=False)
        else:
            self._cold = ca.nlpsol("ipopt_cold", "ipopt", problem, {**base, **derivatives})
        self._warm = ca.nlpsol("ipopt_warm", "ipopt", problem, {**warm, **derivatives})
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
