"""Direct multiple shooting: states at the nodes, RK4 (M substeps) between them.

Decision vector, stage by stage: ``x_0, u_0, x_1, u_1, [s_1], ..., x_N, [s_N]`` (s: slacks of soft
state bounds). Constraints, stage by stage: the gap ``x_{k+1} - F(x_k, u_k) = 0``, then
``x_0 - x0 = 0`` (stage 0) and the soft bounds (the order HPIPM's and FATROP's interfaces read).
The stage cost is the node value l(x_k, u_k) (the seed's Eq. 8).
The path box is not applied to x_0, which the initial-value equality fixes.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.errors import ConfigError
from crazympc.integrators import rk4
from crazympc.ocp import Ocp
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
        return shooting_nlp(ocp, self.N, self.h, F, "dms", desc, symbolic)


def shooting_nlp(
    ocp: Ocp, N: int, h: float, F: ca.Function, method: str, description: str, symbolic: type = ca.SX
) -> Nlp:
    """The multiple-shooting NLP of ``ocp`` on N intervals of length h with the discrete map
    ``F(x, u) -> x_next`` (RK4 for :class:`MultipleShooting`; any other one-step map, e.g. the exact
    discretisation of a linear model, gives the same problem layout and the same solvers)."""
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
        b.constraint("gap", k, x_next - F(xk, uk), 0.0, 0.0)
        if k == 0:
            b.constraint("init", 0, xk - x0, 0.0, 0.0)
        if sk is not None:
            b.soft_box(k, [xk], sk)
            b.cost += ocp.slack_penalty(sk)
        b.cost += ocp.interval_weight(h) * l(xk, uk, x_ref[k], u_ref[k])
        xk = x_next
    if not hard:
        sN = b.var("s", N, n_soft, 0.0, np.inf)
        b.soft_box(N, [xk], sN)
        b.cost += ocp.slack_penalty(sN)
    b.cost += E(xk, x_ref[N])
    return b.build(method, description, h, {"x": h * np.arange(N + 1)}, _structure(ocp, F, h))


def _structure(ocp: Ocp, F: ca.Function, h: float) -> ShootingStructure:
    nx, nu = ocp.nx, ocp.nu
    x, u, pk = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", 2 * nx + nu)
    r = ca.vertcat(x - pk[:nx], u - pk[2 * nx :])
    residual = ca.Function("residual", [x, u, pk], [r], ["x", "u", "p"], ["r"])
    wgt = ocp.interval_weight(h)
    return ShootingStructure(F, residual, wgt * np.r_[ocp.Q, ocp.R], ocp.QN)
