"""The seed report's own way of solving its NMPC problem, kept as the speed baseline.

The report wrote its problem with CasADi's ``Opti`` on MX symbols, every bound as a constraint
(``subject_to``), and IPOPT with its default options; each step sets the previous solution as the
initial guess and calls ``opti.solve()``. This module does the same, on the corrected model (the
project's dynamics function called on MX), so that ``crazympc bench`` measures the project's
solvers against the report's method in one process. With ``inline`` the dynamics are written out as
MX expressions instead of one function call per evaluation (the benchmark's ``baseline-inline``).

It is a reference implementation, not a solver to fly with: it supports hard bounds only.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from crazympc.controller import ControlStep, InputSource
from crazympc.errors import ConfigError
from crazympc.integrators import CollocationScheme
from crazympc.solvers.base import plan_solution
from crazympc.transcription.base import Nlp


class ReportBaseline:
    """Opti + MX + IPOPT defaults, as the report; the same interface as ``NmpcController``.

    Args:
        nlp: The project's NLP of the same problem (used for its OCP, grid and method only).
        degree, scheme: Collocation settings when ``nlp`` is a collocation NLP.
        inline: Write the dynamics out as MX expressions at every use (CasADi inlines the
            dynamics function) instead of calling the function.
    """

    name = "report-baseline"

    #: One constant reference state (13,) per solve, as the seed report: no node-by-node reference.
    takes_reference_horizon = False

    def __init__(self, nlp: Nlp, degree: int = 2, scheme: str = "legendre", inline: bool = False):
        ocp = nlp.ocp
        if ocp.soft is not None:
            raise ConfigError("the report baseline has hard state bounds only (set ocp.soft = false)")
        self.nlp = nlp
        dyn = ocp.dynamics
        N, h, nx, nu = nlp.N, nlp.h, ocp.nx, ocp.nu
        opti = ca.Opti()
        X = opti.variable(nx, N + 1)
        U = opti.variable(nu, N)
        x0 = opti.parameter(nx)
        xr = opti.parameter(nx)
        ur = opti.parameter(nu)

        def f(x: ca.MX, u: ca.MX) -> ca.MX:
            return dyn.f.call([x, u], True, False)[0] if inline else dyn.f(x, u)

        def stage(x: ca.MX, u: ca.MX) -> ca.MX:
            dx, du = x - xr, u - ur
            return ca.dot(dx, ca.DM(ocp.Q) * dx) + ca.dot(du, ca.DM(ocp.R) * du)

        cost = 0
        Xc: list[ca.MX] = []
        opti.subject_to(X[:, 0] == x0)
        bounded = ocp.bounded_states.tolist()
        lo, hi = ocp.x_min[bounded], ocp.x_max[bounded]
        if nlp.method == "dms":
            for k in range(N):
                xk, uk = X[:, k], U[:, k]
                k1 = f(xk, uk)
                k2 = f(xk + h / 2 * k1, uk)
                k3 = f(xk + h / 2 * k2, uk)
                k4 = f(xk + h * k3, uk)
                opti.subject_to(X[:, k + 1] == xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
                cost += ocp.interval_weight(h) * stage(xk, uk)
        else:
            col = CollocationScheme.create(scheme, degree)
            Xc = [opti.variable(nx, degree) for _ in range(N)]
            for k in range(N):
                Z = ca.horzcat(X[:, k], Xc[k])
                for j in range(degree):
                    opti.subject_to(ca.mtimes(Z, ca.DM(col.C[:, j])) == h * f(Xc[k][:, j], U[:, k]))
                    cost += ocp.interval_weight(h) * col.B[j] * stage(Xc[k][:, j], U[:, k])
                    opti.subject_to(opti.bounded(lo, Xc[k][bounded, j], hi))
                opti.subject_to(X[:, k + 1] == ca.mtimes(Z, ca.DM(col.D)))
        for k in range(1, N + 1):
            opti.subject_to(opti.bounded(lo, X[bounded, k], hi))
        for k in range(N):
            opti.subject_to(opti.bounded(ocp.u_min, U[:, k], ocp.u_max))
        dN = X[:, N] - xr
        cost += ca.dot(dN, ca.DM(ocp.QN) * dN)
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False, "record_time": True}, {"print_level": 0, "sb": "yes"})
        self._opti, self._X, self._U, self._x0, self._xr, self._ur = opti, X, U, x0, xr, ur
        self._Xc = Xc
        self._u_hover = dyn.hover_input()
        self._guess: tuple[np.ndarray, np.ndarray, list[np.ndarray]] | None = None
        self._plan: np.ndarray | None = None
        self._age = 0

    def reset(self) -> None:
        self._guess, self._plan, self._age = None, None, 0

    def step(self, x: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> ControlStep:
        """Solve with the previous solution as the initial guess and return the input to apply."""
        opti = self._opti
        t0 = time.perf_counter()
        opti.set_value(self._x0, x)
        opti.set_value(self._xr, x_ref)
        opti.set_value(self._ur, self._u_hover if u_ref is None else u_ref)
        if self._guess is None:
            xs = np.asarray(x, dtype=float)[:, None]
            opti.set_initial(self._X, np.repeat(xs, self.nlp.N + 1, axis=1))
            opti.set_initial(self._U, np.repeat(self._u_hover[:, None], self.nlp.N, axis=1))
            for xc in self._Xc:
                opti.set_initial(xc, np.repeat(xs, xc.shape[1], axis=1))
        else:
            opti.set_initial(self._X, self._guess[0])
            opti.set_initial(self._U, self._guess[1])
            for xc, val in zip(self._Xc, self._guess[2], strict=True):
                opti.set_initial(xc, val)
        try:
            sol = opti.solve()
            ok, getter = True, sol.value
        except RuntimeError:
            ok, getter = False, opti.debug.value
        stats = opti.stats()
        Xs = np.atleast_2d(getter(self._X))
        Us = np.atleast_2d(getter(self._U))
        Xcs = [np.atleast_2d(getter(xc)) for xc in self._Xc]
        t_wall = time.perf_counter() - t0
        solution = plan_solution(
            x=Xs.T.copy(),
            u=Us.T.copy(),
            nlp=self.nlp,
            xc=np.stack(Xcs) if Xcs and "xc" in self.nlp.w_layout.names() else None,
            success=ok,
            status=str(stats.get("return_status", "")),
            iterations=int(stats.get("iter_count", -1)),
            t_solver=float(stats.get("t_wall_total", t_wall)),
            t_wall=t_wall,
            max_violation=float("nan"),
        )
        if ok:
            self._guess = (Xs, Us, Xcs)
            self._plan, self._age = solution.u, 0
            return ControlStep(solution.u[0].copy(), InputSource.SOLUTION, solution, 1, solution.t_solver, t_wall)
        self._age += 1
        if self._plan is not None and self._age < len(self._plan):
            u, src = self._plan[self._age].copy(), InputSource.PREVIOUS_PLAN
        else:
            u, src = self._u_hover.copy(), InputSource.HOVER
        return ControlStep(u, src, solution, 1, solution.t_solver, t_wall)
