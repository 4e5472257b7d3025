"""Linear MPC around hover: the project's OCP on the exact discretisation of f linearised at hover.

The model is the project's 13-state dynamics ``Dynamics.f`` linearised by CasADi (``jacobian``) at
the hover equilibrium (level, at rest, ``u = u_hover``; position does not enter f, so the model
holds at any hover position), and discretised with a zero-order hold over h exactly
(``scipy.signal.cont2discrete``, a matrix exponential):

    x_{k+1} = x_hover + Ad (x_k - x_hover) + Bd (u_k - u_hover)

Why the 13-state quaternion model and not a 12-state error model: it keeps the OCP of ``ocp.py``
exactly (the same Q on the four quaternion entries, R, QN = terminal_factor Q, box, rate bound,
soft-constraint slacks and cost scaling, with no weight conversion), the same stage-wise NLP
layout (:func:`crazympc.transcription.multiple_shooting.shooting_nlp`) and therefore the same
controller: :class:`~crazympc.controller.NmpcController` with its warm start (shifted primal and
dual solution), cold retry, and its fallback (the previous plan, then hover: a failed QP is never
applied), and its per-step solver time. At hover the row and the column of qw in A are zero
(d qw/dt = -1/2 q_vec . w vanishes to first order, and nothing depends on qw to first order), so
qw is a constant, uncontrollable mode whose cost term is a constant: the QP has the same minimiser
as the 12-state model with attitude error theta = 2 q_vec and weight Q_q / 4 on theta.

The transcribed problem is a convex QP (quadratic cost, linear constraints); it is built once as
``casadi.qpsol`` with OSQP (qpOASES, which CasADi 3.8.2 also ships, on request) and
called once per step with the measured state and the references as parameters (warm-started
from the shifted previous primal-dual solution; OSQP refactorises its KKT matrix on every call,
as CasADi's interface always passes the matrices).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import StrEnum

import casadi as ca
import numpy as np
from scipy.signal import cont2discrete

from crazympc.controller import ControllerOptions, NmpcController
from crazympc.dynamics import Dynamics, hover_state
from crazympc.errors import ConfigError, SolverError
from crazympc.ocp import Ocp
from crazympc.solvers.base import NlpSolution, ViolationMeter, call_nlpsol
from crazympc.transcription.base import Nlp, check_grid
from crazympc.transcription.multiple_shooting import shooting_nlp


@dataclass(frozen=True)
class HoverLinearisation:
    """``x_dot ~= A (x - x_hover) + B (u - u_hover)`` around the hover equilibrium.

    Attributes:
        x_hover: The equilibrium state (13,): at the origin, level, at rest.
        u_hover: The hover input (4,), in the dynamics' input unit.
        A: df/dx at hover (13, 13), 1/s.
        B: df/du at hover (13, 4), per input unit and second.
    """

    x_hover: np.ndarray
    u_hover: np.ndarray
    A: np.ndarray
    B: np.ndarray

    def discretise(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold discretisation over h s: (Ad (13, 13), Bd (13, 4))."""
        nx, nu = self.B.shape
        Ad, Bd, *_ = cont2discrete((self.A, self.B, np.eye(nx), np.zeros((nx, nu))), h, method="zoh")
        return np.asarray(Ad), np.asarray(Bd)

    def step_function(self, h: float) -> ca.Function:
        """``F(x, u) -> x_next``: the affine one-step map over h s."""
        Ad, Bd = self.discretise(h)
        nx, nu = self.B.shape
        x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        x_next = self.x_hover + ca.mtimes(ca.DM(Ad), x - self.x_hover) + ca.mtimes(ca.DM(Bd), u - self.u_hover)
        return ca.Function("F_linear", [x, u], [x_next], ["x", "u"], ["xf"])


def linearise_at_hover(dynamics: Dynamics) -> HoverLinearisation:
    """The Jacobians of ``dynamics.f`` at hover (CasADi automatic differentiation).

    Raises:
        SolverError: the hover input does not make hover an equilibrium of f (a broken parameter set).
    """
    x, u = ca.SX.sym("x", dynamics.nx), ca.SX.sym("u", dynamics.nu)
    xdot = dynamics.f(x, u)
    jac = ca.Function("hover_jacobians", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u), xdot])
    x_h, u_h = hover_state(), dynamics.hover_input()
    A, B, f0 = (np.asarray(v) for v in jac(x_h, u_h))
    if not np.all(np.abs(f0) < 1e-9 * max(1.0, dynamics.params.gravity)):
        raise SolverError(f"hover is not an equilibrium of the dynamics: f(x_hover, u_hover) = {f0.ravel().tolist()}")
    return HoverLinearisation(x_hover=x_h, u_hover=u_h, A=A, B=B)


@dataclass(frozen=True)
class LinearShooting:
    """The transcription of an OCP on the hover linearisation (exact ZOH between the nodes).

    Attributes:
        N: Number of intervals.
        h: Interval length, s.
    """

    N: int = 20
    h: float = 0.05

    def __post_init__(self) -> None:
        check_grid(self.N, self.h)

    def transcribe(self, ocp: Ocp, symbolic: type = ca.SX) -> Nlp:
        """The QP of ``ocp`` on the linear model of ``ocp.dynamics`` (states at the nodes)."""
        F = linearise_at_hover(ocp.dynamics).step_function(self.h)
        desc = f"linear MPC at hover, exact ZOH, N={self.N}, h={self.h:g} s"
        return shooting_nlp(ocp, self.N, self.h, F, "lmpc", desc, symbolic)


class QpPlugin(StrEnum):
    """QP solvers offered through ``casadi.qpsol`` (both shipped with CasADi 3.8.2).

    HPIPM, also shipped, is not offered: through ``qpsol`` with its automatic structure detection
    it failed 6 of the 23 QPs of the set-point task here (and took up to 0.8 s on one).
    """

    OSQP = "osqp"
    QPOASES = "qpoases"


@dataclass(frozen=True)
class QpOptions:
    """QP solver settings.

    Attributes:
        plugin: ``osqp`` (default; ADMM, sparse) or ``qpoases`` (active set, dense: exact but
            about 10x slower here).
        eps_abs, eps_rel: OSQP's absolute and relative tolerances. Measured on the set-point task
            against qpOASES: 1e-5 puts the first input within 3e-5 krpm of the exact QP solution;
            OSQP's own default 1e-3 only within 2e-3 krpm, with 1e-2 violations in the plan.
        max_iter: OSQP's ADMM iteration limit (a QP that hits it is a failure, never applied).
        polish: OSQP's solution polishing (an active-set refinement: active bounds met exactly).
    """

    plugin: QpPlugin = QpPlugin.OSQP
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 10000
    polish: bool = True

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "plugin", QpPlugin(self.plugin))
        except ValueError:
            raise ConfigError(
                f"lmpc.plugin = {self.plugin!r} is unknown; allowed: {[p.value for p in QpPlugin]}"
            ) from None
        for name in ("eps_abs", "eps_rel"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"lmpc.{name} = {value!r} must be a positive finite number")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ConfigError(f"lmpc.max_iter = {self.max_iter!r} must be a positive integer")
        if not isinstance(self.polish, bool):
            raise ConfigError(f"lmpc.polish = {self.polish!r} must be true or false")

    def casadi_options(self) -> dict:
        """The ``qpsol`` options of the chosen plugin."""
        opts: dict = {"error_on_fail": False, "record_time": True}
        if self.plugin is QpPlugin.OSQP:
            opts["osqp"] = {
                "eps_abs": float(self.eps_abs),
                "eps_rel": float(self.eps_rel),
                "max_iter": int(self.max_iter),
                "polish": bool(self.polish),
                "verbose": False,
            }
            opts["warm_start_primal"] = True
            opts["warm_start_dual"] = True
        else:
            opts["printLevel"] = "none"
        return opts


class QpSolver:
    """A ``casadi.qpsol`` built once for the QP of a :class:`LinearShooting` NLP (an NlpSolver).

    Args:
        nlp: The transcribed linear problem.
        options: QP solver settings.

    Raises:
        SolverError: the problem is not a QP, or the plugin cannot be created.
    """

    def __init__(self, nlp: Nlp, options: QpOptions | None = None):
        self.nlp = nlp
        self.options = options or QpOptions()
        self.name = f"qpsol-{self.options.plugin.value}"
        problem = {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g}
        try:
            self._solver = ca.qpsol("lmpc", self.options.plugin.value, problem, self.options.casadi_options())
        except RuntimeError as exc:
            raise SolverError(f"cannot build the {self.options.plugin.value} QP solver: {exc}") from None
        self._violation = ViolationMeter(nlp)
        #: Largest change the projection onto the variable bounds made in the last solve.
        self.last_projection = 0.0

    def solve(
        self,
        p: np.ndarray,
        w0: np.ndarray,
        lam_w0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
    ) -> NlpSolution:
        """Solve the QP for the parameters ``p``, warm-started from the primal-dual guess.

        OSQP (ADMM) meets bounds only to its tolerance; the primal solution is returned projected
        onto the variable bounds (the input box among them), a change of the order of ``eps_abs``,
        and its violation measured after the projection.
        """
        args: dict = {"x0": w0, "p": p}
        if lam_w0 is not None:
            args["lam_x0"] = lam_w0
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        sol = call_nlpsol(self._solver, self.nlp, self._violation, args)
        if not np.isfinite(sol.w).all():
            return sol
        w = np.clip(sol.w, self.nlp.lbw, self.nlp.ubw)
        self.last_projection = float(np.max(np.abs(w - sol.w), initial=0.0))
        return dataclasses.replace(sol, w=w, max_violation=self._violation(w, args["p"]))


def build_linear_mpc(
    ocp: Ocp,
    N: int,
    h: float,
    qp: QpOptions | None = None,
    controller: ControllerOptions | None = None,
) -> NmpcController:
    """The linear MPC of ``ocp`` on N intervals of h s: an NmpcController around the QP.

    Raises:
        ConfigError: an invalid grid or QP option.
        SolverError: the QP solver cannot be built.
    """
    nlp = LinearShooting(N=N, h=h).transcribe(ocp)
    return NmpcController(nlp, QpSolver(nlp, qp), controller or ControllerOptions())
