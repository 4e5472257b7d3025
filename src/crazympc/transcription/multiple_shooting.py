"""Direct multiple shooting: states at the nodes, RK4 (M substeps) between them.

Decision vector, stage by stage: ``x_0, u_0, x_1, u_1, [s_1], ..., x_N, [s_N]`` (s: slacks of soft
state bounds). Constraints, stage by stage: the gap ``x_{k+1} - F(x_k, u_k) = 0``, then
``x_0 - x0 = 0`` (stage 0) and the soft bounds (the order HPIPM's and FATROP's interfaces read).
The stage cost is the node value l(x_k, u_k) (the seed's Eq. 8), or with ``cost_quadrature =
integral`` (the report's authors' code) the RK4 quadrature of l over the interval: l integrated as an
extra state along the same RK4 substeps, ``(1/6M) sum_j (l1 + 2 l2 + 2 l3 + l4)`` at the stage states
of each substep, the reference interpolated linearly between the nodes (:func:`rk4_cost`).
The path box is not applied to x_0, which the initial-value equality fixes.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.errors import ConfigError
from crazympc.integrators import rk4
from crazympc.ocp import CostQuadrature, Ocp
from crazympc.transcription.base import Nlp, NlpBuilder, ShootingStructure, check_grid


@dataclass(frozen=True)
class MultipleShooting:
    """Direct multiple shooting with RK4.

    Attributes:
        N: Number of shooting intervals.
        h: Interval length, s.
        substeps: RK4 steps per interval (M).
    """

    N: int = 20
    h: float = 0.01
    substeps: int = 1

    def __post_init__(self) -> None:
        check_grid(self.N, self.h)
        if isinstance(self.substeps, bool) or int(self.substeps) != self.substeps or self.substeps < 1:
            raise ConfigError(f"transcription substeps must be a positive integer, got {self.substeps!r}")

    def transcribe(self, ocp: Ocp, symbolic: type = ca.SX) -> Nlp:
        """The NLP of ``ocp``; ``symbolic=casadi.MX`` keeps every stage function as a call (for code
        generation), ``casadi.SX`` (default) inlines and expands everything."""
        F = rk4(ocp.dynamics.f, self.h, self.substeps)
        desc = f"multiple shooting, RK4 x{self.substeps}, N={self.N}, h={self.h:g} s"
        quadrature = None
        if ocp.cost_quadrature is CostQuadrature.INTEGRAL:
            quadrature = rk4_cost(ocp, self.h, self.substeps)
            desc += ", RK4 quadrature cost"
        return shooting_nlp(ocp, self.N, self.h, F, "dms", desc, symbolic, quadrature)

    def step_map(self, ocp: Ocp) -> ca.Function:
        """The NLP's own one-interval map ``(x, u) -> x_next`` (RK4, ``substeps`` steps)."""
        return rk4(ocp.dynamics.f, self.h, self.substeps)


#: RK4's quadrature: stage nodes (fractions of a substep) and weights (times 1/6).
_RK4_C, _RK4_B = (0.0, 0.5, 0.5, 1.0), (1.0, 2.0, 2.0, 1.0)


def rk4_cost(ocp: Ocp, h: float, substeps: int) -> ca.Function:
    """One RK4 interval with the stage cost integrated along it as an extra state.

    Returns:
        ``casadi.Function('F_cost', [x, u, x_ref0, x_ref1, u_ref], [xf, l_mean, r])``: the end state
        (the same expression as :func:`~crazympc.integrators.rk4`), the mean of l over the interval
        (the RK4 quadrature of l divided by h; l at the stage states of every substep with weights
        1, 2, 2, 1 over 6 M, the state reference interpolated linearly from ``x_ref0`` at the start
        to ``x_ref1`` at the end) and the residual ``r`` (the stage states' deviations, substep by
        substep, then ``u - u_ref``) whose squared norm with :func:`rk4_cost_weights` is ``l_mean``.
    """
    f, l, nx, nu = ocp.dynamics.f, ocp.stage_cost(), ocp.nx, ocp.nu
    x, u, ur = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("u_ref", nu)
    xr0, xr1 = ca.SX.sym("x_ref0", nx), ca.SX.sym("x_ref1", nx)
    dt = h / substeps
    xk, l_mean, res = x, 0, []
    for j in range(int(substeps)):
        k1 = f(xk, u)
        k2 = f(xk + dt / 2 * k1, u)
        k3 = f(xk + dt / 2 * k2, u)
        k4 = f(xk + dt * k3, u)
        stages = (xk, xk + dt / 2 * k1, xk + dt / 2 * k2, xk + dt * k3)
        for c, b, xs in zip(_RK4_C, _RK4_B, stages, strict=True):
            tau = (j + c) / substeps
            ref = (1 - tau) * xr0 + tau * xr1
            l_mean += b / (6 * substeps) * l(xs, u, ref, ur)
            res.append(xs - ref)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    r = ca.vertcat(*res, u - ur)
    names = ["x", "u", "x_ref0", "x_ref1", "u_ref"]
    return ca.Function("F_cost", [x, u, xr0, xr1, ur], [xk, l_mean, r], names, ["xf", "l_mean", "r"])


def rk4_cost_weights(ocp: Ocp, substeps: int) -> np.ndarray:
    """The diagonal weight of :func:`rk4_cost`'s residual: ``b_i / (6 M) Q`` per stage state, then R."""
    w = [b / (6 * substeps) * ocp.Q for _ in range(int(substeps)) for b in _RK4_B]
    return np.concatenate([*w, ocp.R])


def shooting_nlp(
    ocp: Ocp,
    N: int,
    h: float,
    F: ca.Function,
    method: str,
    description: str,
    symbolic: type = ca.SX,
    quadrature: ca.Function | None = None,
) -> Nlp:
    """The multiple-shooting NLP of ``ocp`` on N intervals of length h with the discrete map
    ``F(x, u) -> x_next`` (RK4 for :class:`MultipleShooting`; any other one-step map, e.g. the exact
    discretisation of a linear model, gives the same problem layout and the same solvers).
    ``quadrature``: :func:`rk4_cost` for the integral stage cost (it gives the end state too); ``None``:
    l at the nodes."""
    nx, nu = ocp.nx, ocp.nu
    l, E = ocp.stage_cost(), ocp.terminal_cost()
    b = NlpBuilder(ocp, N, symbolic)
    x0, x_ref, u_ref = b.ocp_parameters()
    hard, n_soft, x_lo, x_hi = b.state_bounds()
    inf = np.full(nx, np.inf)

    xk = b.var("x", 0, nx, -inf, inf)
    for k in range(N):
        uk = b.var("u", k, nu, ocp.u_min, ocp.u_max)
        sk = b.var("s", k, n_soft, 0.0, np.inf) if not hard and k > 0 else None
        x_next = b.var("x", k + 1, nx, x_lo, x_hi)
        # Stage k's constraints, the gap first (the order structure-exploiting solvers read).
        if quadrature is None:
            x_end, l_mean = F(xk, uk), None
        else:
            x_end, l_mean, _ = quadrature(xk, uk, x_ref[k], x_ref[k + 1], u_ref[k])
        b.constraint("gap", k, x_next - x_end, 0.0, 0.0)
        if k == 0:
            b.constraint("init", 0, xk - x0, 0.0, 0.0)
        if sk is not None:
            b.soft_box(k, [xk], sk)
            b.cost += ocp.slack_penalty(sk)
        if l_mean is None:  # the node value, built where it always was (the same NLP as before)
            l_mean = l(xk, uk, x_ref[k], u_ref[k])
        b.cost += ocp.interval_weight(h) * l_mean
        xk = x_next
    if not hard:
        sN = b.var("s", N, n_soft, 0.0, np.inf)
        b.soft_box(N, [xk], sN)
        b.cost += ocp.slack_penalty(sN)
    b.cost += E(xk, x_ref[N])
    return b.build(method, description, h, {"x": h * np.arange(N + 1)}, _structure(ocp, F, h, quadrature))


def _structure(ocp: Ocp, F: ca.Function, h: float, quadrature: ca.Function | None) -> ShootingStructure:
    nx, nu = ocp.nx, ocp.nu
    x, u, pk = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", 2 * nx + nu)
    wgt = ocp.interval_weight(h)
    if quadrature is None:
        r, weights = ca.vertcat(x - pk[:nx], u - pk[2 * nx :]), np.r_[ocp.Q, ocp.R]
    else:
        r = quadrature(x, u, pk[:nx], pk[nx : 2 * nx], pk[2 * nx :])[2]
        weights = rk4_cost_weights(ocp, (r.numel() - nu) // (4 * nx))
    residual = ca.Function("residual", [x, u, pk], [r], ["x", "u", "p"], ["r"])
    return ShootingStructure(F, residual, wgt * weights, ocp.QN)
