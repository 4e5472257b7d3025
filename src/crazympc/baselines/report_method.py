"""The report's method, in its two forms, and the one factory that builds either.

* ``nlpsol`` (:class:`ReportForm.NLPSOL`, the benchmark's and the study's ``baseline``): the method as
  the authors' published code runs it, a raw ``nlpsol('ipopt')`` on the expanded SX NLP with every
  bound in lbx/ubx and an unshifted primal warm start
  (:class:`~crazympc.baselines.authors_method.AuthorsMethod`). Every "x the report's method" ratio
  is against this one.
* ``opti`` (:class:`ReportForm.OPTI`, ``baseline-opti``): the problem written with CasADi's ``Opti``
  on MX symbols, every bound a constraint (``subject_to``), IPOPT with its default options, the
  previous solution as the initial guess (:class:`OptiReportMethod`, the project's reading of the
  report's text before the authors' code was read). A second, slower reference, labelled as such.
  With ``inline`` the dynamics are written out as MX expressions instead of one function call per
  evaluation (``baseline-inline``).

Build either with :func:`build_report_method` from the project's NLP of the configured problem.
The nlpsol form takes the project NLP's cost and input reference, whatever the configuration chose.
The Opti form writes its own: the node value of l for multiple shooting, or RK4's quadrature of l at
its stage states when the OCP's ``cost_quadrature`` is ``integral`` (read when the OCP has it), the
collocation-point quadrature for collocation, and the OCP's input reference; its state reference is
one constant state per solve. Both are reference implementations,
not solvers to fly with: hard bounds only.
"""

from __future__ import annotations

import re
import time
from enum import StrEnum

import casadi as ca
import numpy as np

from crazympc.baselines.authors_method import AuthorsMethod
from crazympc.controller import ControlStep, InputSource
from crazympc.errors import ConfigError
from crazympc.integrators import CollocationFamily, CollocationScheme
from crazympc.solvers.base import plan_solution
from crazympc.transcription.base import Nlp

#: RK4's quadrature weights (times 1/6 per substep) of the stage states.
_RK4_B = (1.0, 2.0, 2.0, 1.0)


class ReportForm(StrEnum):
    """Which form of the report's method :func:`build_report_method` builds."""

    NLPSOL = "nlpsol"  # as the authors ran it: SX nlpsol, bounds in lbx/ubx, unshifted warm start
    OPTI = "opti"  # Opti on MX, bounds as constraints: the second, slower reference


def build_report_method(
    nlp: Nlp, form: ReportForm | str = ReportForm.NLPSOL, *, inline: bool = False, project_x0: bool = True
) -> AuthorsMethod | OptiReportMethod:
    """The report's method on the problem of ``nlp`` (the project's uncondensed NLP of the configured
    problem: same dynamics, cost, bounds and grid).

    Args:
        nlp: The project's NLP (SX, hard bounds, collocation states as variables for collocation).
        form: ``nlpsol`` (the authors' form, the benchmark's ``baseline``) or ``opti``.
        inline: Opti form only: the dynamics written out as MX expressions (``baseline-inline``).
        project_x0: nlpsol form only: clip a measured state outside the box onto it
            (:class:`~crazympc.baselines.authors_method.AuthorsMethod`).

    Raises:
        ConfigError: an unknown form, ``inline`` with the nlpsol form, or an NLP the form cannot take.
    """
    try:
        chosen = ReportForm(form)
    except ValueError:
        raise ConfigError(f"report method form {form!r} is unknown; allowed: {[f.value for f in ReportForm]}") from None
    if chosen is ReportForm.NLPSOL:
        if inline:
            raise ConfigError("inline dynamics are an Opti-form variant (form = 'opti')")
        return AuthorsMethod(nlp, project_x0=project_x0)
    scheme = collocation_of(nlp)
    if scheme is None:
        return OptiReportMethod(nlp, inline=inline, substeps=substeps_of(nlp))
    return OptiReportMethod(nlp, scheme.degree, scheme.family.value, inline=inline)


def substeps_of(nlp: Nlp) -> int:
    """The RK4 substeps per interval of a multiple-shooting NLP, as its description states them
    (``"multiple shooting, RK4 x2, ..."``, written by
    :class:`~crazympc.transcription.multiple_shooting.MultipleShooting`).

    Raises:
        ConfigError: a description that names no RK4 substeps.
    """
    found = re.search(r"RK4 x(\d+)", nlp.description)
    if found is None:
        raise ConfigError(f"the Opti form needs an RK4 multiple-shooting NLP; got {nlp.description}")
    return int(found.group(1))


def collocation_of(nlp: Nlp) -> CollocationScheme | None:
    """The collocation scheme of a collocation NLP, read from its collocation-point times; ``None``
    for an NLP without collocation states.

    Raises:
        ConfigError: collocation points of no known family.
    """
    times = nlp.node_times.get("xc")
    if times is None:
        return None
    tau = np.asarray(times, dtype=float)[0] / nlp.h
    for family in CollocationFamily:
        scheme = CollocationScheme.create(family, len(tau))
        if np.allclose(scheme.tau, tau, rtol=0, atol=1e-12):
            return scheme
    raise ConfigError(f"collocation points {tau.tolist()} of {nlp.description} are of no known family")


class OptiReportMethod:
    """Opti + MX + IPOPT defaults, the project's first reading of the report; the same interface
    as ``NmpcController``.

    Args:
        nlp: The project's NLP of the same problem (used for its OCP, grid and method only).
        degree, scheme: Collocation settings when ``nlp`` is a collocation NLP.
        substeps: RK4 steps per interval when ``nlp`` is a multiple-shooting NLP.
        inline: Write the dynamics out as MX expressions at every use (CasADi inlines the
            dynamics function) instead of calling the function.
    """

    name = "report-method-opti"

    #: One constant reference state (13,) per solve, as the seed report: no node-by-node reference.
    takes_reference_horizon = False

    def __init__(self, nlp: Nlp, degree: int = 2, scheme: str = "legendre", inline: bool = False, substeps: int = 1):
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
            dt = h / substeps
            integral = str(getattr(ocp, "cost_quadrature", "node")) == "integral"
            for k in range(N):
                xk, uk = X[:, k], U[:, k]
                xe, l_mean = xk, 0
                for _ in range(substeps):
                    k1 = f(xe, uk)
                    k2 = f(xe + dt / 2 * k1, uk)
                    k3 = f(xe + dt / 2 * k2, uk)
                    k4 = f(xe + dt * k3, uk)
                    if integral:  # RK4's quadrature of l at its stage states (a constant reference)
                        stages = (xe, xe + dt / 2 * k1, xe + dt / 2 * k2, xe + dt * k3)
                        l_mean += sum(b / (6 * substeps) * stage(xs, uk) for b, xs in zip(_RK4_B, stages, strict=True))
                    xe = xe + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                opti.subject_to(X[:, k + 1] == xe)
                cost += ocp.interval_weight(h) * (l_mean if integral else stage(xk, uk))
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
        # the configured input reference of the R term (a fixed one, else the hover input)
        self._u_ref = getattr(ocp, "input_reference", dyn.hover_input)()
        self._guess: tuple[np.ndarray, np.ndarray, list[np.ndarray]] | None = None
        self._plan: np.ndarray | None = None
        self._age = 0
        self.authors_times: list[float] = []

    @property
    def h(self) -> float:
        """Control period, s (the NLP's interval length)."""
        return self.nlp.h

    def reset(self) -> None:
        """Forget the warm start, the last plan and the recorded times."""
        self._guess, self._plan, self._age = None, None, 0
        self.authors_times = []

    def step(self, x: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> ControlStep:
        """Solve with the previous solution as the initial guess and return the input to apply."""
        opti = self._opti
        t0 = time.perf_counter()
        opti.set_value(self._x0, x)
        opti.set_value(self._xr, x_ref)
        opti.set_value(self._ur, self._u_ref if u_ref is None else u_ref)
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
        tt = time.time()
        try:
            sol = opti.solve()
            ok, getter = True, sol.value
        except RuntimeError:
            ok, getter = False, opti.debug.value
        self.authors_times.append(time.time() - tt)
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


#: The name the Opti form had before the authors' form was added.
ReportBaseline = OptiReportMethod
