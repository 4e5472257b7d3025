"""Direct collocation: the states at the collocation points are decision variables.

Decision vector, stage by stage: ``x_k, u_k, xc_k (13 x d), [s_k]`` and finally ``x_N, [s_N]``.
Constraints, stage by stage: continuity ``x_{k+1} - sum_r D_r Z_r = 0``, then ``x_0 - x0 = 0``
(stage 0), the collocation equations of interval k (13 d rows) and the soft bounds. Path constraints hold at
the nodes (not x_0) and at every collocation point; the cost is the quadrature
``sum_j B_j l(xc_kj, u_k, x_ref(t_kj))`` of the stage cost over each interval, with the reference
interpolated linearly between nodes (the collocation points only, not the nodes: the Gauss
quadrature the report's authors' code uses, so ``cost_quadrature`` ``node`` and ``integral`` give
the same collocation NLP; with ``cost_scaling = per_second`` it is ``sum_j h B_j l``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.integrators import CollocationFamily, CollocationScheme
from crazympc.ocp import Ocp
from crazympc.transcription.base import ImplicitStage, Nlp, NlpBuilder, ShootingStructure, check_grid


@dataclass(frozen=True)
class DirectCollocation:
    """Direct collocation with Gauss-Legendre or Radau IIA points.

    Attributes:
        N: Number of intervals.
        h: Interval length, s.
        degree: Collocation points per interval, 1..5.
        scheme: ``legendre`` or ``radau``.
        condensed: Eliminate the collocation states interval by interval (a collocation, i.e.
            implicit Runge-Kutta, integrator inside multiple shooting): the NLP then has states at
            the nodes only, the same solution, and the shooting structure the SQP and RTI solvers
            need. ``False`` keeps the report's full form with the collocation states as variables.
    """

    N: int = 20
    h: float = 0.05
    degree: int = 2
    scheme: CollocationFamily = CollocationFamily.LEGENDRE
    condensed: bool = False

    def __post_init__(self) -> None:
        check_grid(self.N, self.h)
        object.__setattr__(self, "scheme", CollocationScheme.create(self.scheme, self.degree).family)

    @property
    def collocation(self) -> CollocationScheme:
        return CollocationScheme.create(self.scheme, self.degree)

    def step_map(self, ocp: Ocp) -> ca.Function:
        """The NLP's own one-interval map ``(x, u) -> x_next``: the collocation equations solved by
        Newton's method (:meth:`~crazympc.integrators.CollocationScheme.integrator`)."""
        return self.collocation.integrator(ocp.dynamics.f, self.h)

    def transcribe(self, ocp: Ocp, symbolic: type = ca.SX) -> Nlp:
        """The NLP of ``ocp``; ``symbolic=casadi.MX`` keeps every stage function as a call (for code
        generation), ``casadi.SX`` (default) inlines and expands everything."""
        if self.condensed:
            return self._transcribe_condensed(ocp)
        N, h, nx, nu, d = self.N, self.h, ocp.nx, ocp.nu, self.degree
        col = self.collocation
        residual = col.residual(ocp.dynamics.f, h)
        l, E = ocp.stage_cost(), ocp.terminal_cost()
        b = NlpBuilder(ocp, N, symbolic)
        x0, x_ref, u_ref = b.ocp_parameters()
        hard, n_soft, x_lo, x_hi = b.state_bounds()
        inf = np.full(nx, np.inf)

        xk = b.var("x", 0, nx, -inf, inf)
        for k in range(N):
            uk = b.var("u", k, nu, ocp.u_min, ocp.u_max)
            xc = b.var("xc", k, (nx, d), x_lo, x_hi)
            sk = b.var("s", k, n_soft, 0.0, np.inf) if not hard else None
            x_next = b.var("x", k + 1, nx, x_lo, x_hi)
            res, x_end = residual(xk, xc, uk)
            # Stage k's constraints, continuity first (the order structure-exploiting solvers read).
            b.constraint("continuity", k, x_next - x_end, 0.0, 0.0)
            if k == 0:
                b.constraint("init", 0, xk - x0, 0.0, 0.0)
            b.constraint("collocation", k, res, 0.0, 0.0)
            if sk is not None:
                points = [xc[:, j] for j in range(d)] + ([xk] if k > 0 else [])
                b.soft_box(k, points, sk)
                b.cost += ocp.slack_penalty(sk)
            quad = 0
            for j in range(d):
                ref = (1 - col.tau[j]) * x_ref[k] + col.tau[j] * x_ref[k + 1]
                quad += col.B[j] * l(xc[:, j], uk, ref, u_ref[k])
            b.cost += ocp.interval_weight(h) * quad
            xk = x_next
        if not hard:
            sN = b.var("s", N, n_soft, 0.0, np.inf)
            b.soft_box(N, [xk], sN)
            b.cost += ocp.slack_penalty(sN)
        b.cost += E(xk, x_ref[N])
        desc = f"direct collocation, {col.family.value} degree {d}, N={N}, h={h:g} s"
        times = {
            "x": h * np.arange(N + 1),
            "xc": h * (np.arange(N)[:, None] + col.tau[None, :]),
        }
        return b.build("dc", desc, h, times)

    def _transcribe_condensed(self, ocp: Ocp) -> Nlp:
        """Collocation states eliminated per interval by Newton's method (an MX NLP)."""
        N, h, nx, nu, d = self.N, self.h, ocp.nx, ocp.nu, self.degree
        col = self.collocation
        step = col.implicit_step(ocp.dynamics.f, h)
        l, E = ocp.stage_cost(), ocp.terminal_cost()
        b = NlpBuilder(ocp, N, ca.MX)
        x0, x_ref, u_ref = b.ocp_parameters()
        hard, n_soft, x_lo, x_hi = b.state_bounds()
        idx = ocp.bounded_states.tolist()
        inf = np.full(nx, np.inf)
        wgt = ocp.interval_weight(h)

        xk = b.var("x", 0, nx, -inf, inf)
        for k in range(N):
            uk = b.var("u", k, nu, ocp.u_min, ocp.u_max)
            sk = b.var("s", k, n_soft, 0.0, np.inf) if not hard else None
            x_next = b.var("x", k + 1, nx, x_lo, x_hi)
            xf, xc = step(xk, uk)
            b.constraint("gap", k, x_next - xf, 0.0, 0.0)
            if k == 0:
                b.constraint("init", 0, xk - x0, 0.0, 0.0)
            if hard:
                b.constraint("path", k, xc[idx, :], np.tile(ocp.x_min[idx], d), np.tile(ocp.x_max[idx], d))
            else:
                b.soft_box(k, [xc[:, j] for j in range(d)] + ([xk] if k > 0 else []), sk)
                b.cost += ocp.slack_penalty(sk)
            quad = 0
            for j in range(d):
                ref = (1 - col.tau[j]) * x_ref[k] + col.tau[j] * x_ref[k + 1]
                quad += col.B[j] * l(xc[:, j], uk, ref, u_ref[k])
            b.cost += wgt * quad
            xk = x_next
        if not hard:
            sN = b.var("s", N, n_soft, 0.0, np.inf)
            b.soft_box(N, [xk], sN)
            b.cost += ocp.slack_penalty(sN)
        b.cost += E(xk, x_ref[N])
        desc = f"direct collocation (condensed), {col.family.value} degree {d}, N={N}, h={h:g} s"
        return b.build("dc", desc, h, {"x": h * np.arange(N + 1)}, self._structure(ocp, step, col))

    def _structure(self, ocp: Ocp, step: ca.Function, col: CollocationScheme) -> ShootingStructure:
        nx, nu, d = ocp.nx, ocp.nu, self.degree
        idx = ocp.bounded_states.tolist()
        x, u, pk = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", 2 * nx + nu)
        xf, xc = step(x, u)
        imp = self._implicit(ocp, col)
        r = imp.residual(x, u, ca.vec(xc), pk)
        wgt = ocp.interval_weight(self.h)
        weights = wgt * np.r_[np.concatenate([col.B[j] * ocp.Q for j in range(d)]), col.B.sum() * ocp.R]
        return ShootingStructure(
            linearization=self._linearization(ocp, step, col, imp),
            exact_linearization=self._exact_linearization(ocp, step, col, imp, weights[: nx * d]),
            F=ca.Function("F", [x, u], [xf], ["x", "u"], ["xf"]),
            residual=ca.Function("residual", [x, u, pk], [r], ["x", "u", "p"], ["r"]),
            weights=weights,
            terminal_weights=ocp.QN,
            path=ca.Function("path", [x, u], [ca.vec(xc[idx, :])], ["x", "u"], ["c"]),
            c_min=np.tile(ocp.x_min[idx], d),
            c_max=np.tile(ocp.x_max[idx], d),
            successor=ca.Function("successor", [x, u], [xf, ca.vec(xc[idx, :])], ["x", "u"], ["xf", "c"]),
            implicit=imp,
        )

    def _implicit(self, ocp: Ocp, col: CollocationScheme) -> ImplicitStage:
        """The interval's pieces for the glue's own Newton solve (see :class:`ImplicitStage`): the
        same equations, Euler guess and tolerance as :meth:`CollocationScheme.implicit_step`; its
        ``residual`` is the one cost residual of the interval (the collocation-point states against
        the reference interpolated between the nodes, then the input against its reference), which
        the other linearisations call too."""
        nx, nu, d, h = ocp.nx, ocp.nu, self.degree, self.h
        idx = ocp.bounded_states.tolist()
        res = col.residual(ocp.dynamics.f, h)
        x, u, z, pk = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("z", nx * d), ca.SX.sym("p", 2 * nx + nu)
        Z = ca.reshape(z, nx, d)
        G, xf = res(x, Z, u)
        refs = [(1 - col.tau[j]) * pk[:nx] + col.tau[j] * pk[nx : 2 * nx] for j in range(d)]
        r = ca.vertcat(*[Z[:, j] - refs[j] for j in range(d)], u - pk[2 * nx :])
        return ImplicitStage(
            G=ca.Function("irk_G", [x, z, u], [ca.vec(G)], ["x", "z", "u"], ["G"]),
            guess=col.euler_guess(ocp.dynamics.f, h),
            end=ca.Function("irk_end", [x, z], [xf], ["x", "z"], ["xf"]),
            residual=ca.Function("irk_residual", [x, u, z, pk], [r], ["x", "u", "z", "p"], ["r"]),
            path=ca.Function("irk_path", [z], [ca.vec(Z[idx, :])], ["z"], ["c"]),
        )

    def _linearization(self, ocp: Ocp, step: ca.Function, col: CollocationScheme, imp: ImplicitStage) -> ca.Function:
        """Sensitivities of one interval by the implicit function theorem: with the collocation
        residual G(x, xc, u) = 0 solved, d xc / d(x, u) = -G_xc^{-1} G_(x,u) (one sparse QR of G_xc per
        interval, shared by all 17 directions), then the end state, cost residual and path
        constraints follow linearly from xc."""
        nx, nu, d = ocp.nx, ocp.nu, self.degree
        idx = ocp.bounded_states.tolist()
        res = col.residual(ocp.dynamics.f, self.h)
        xs, us, xcs = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("xc", nx * d)
        G, _ = res(xs, ca.reshape(xcs, nx, d), us)
        G = ca.vec(G)
        jac = ca.Function("collocation_jac", [xs, xcs, us], [ca.jacobian(G, xcs), ca.jacobian(G, ca.vertcat(xs, us))])
        x, u, pk = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", 2 * nx + nu)
        xf, xc = step(x, u)
        Gz, Gxu = jac(x, ca.vec(xc), u)
        S = -ca.solve(Gz, Gxu, "qr")  # d vec(xc) / d(x, u), (nx d, nx + nu)
        Sj = [S[j * nx : (j + 1) * nx, :] for j in range(d)]
        dxf = col.D[0] * ca.horzcat(ca.MX.eye(nx), ca.MX(nx, nu))
        for j in range(d):
            dxf += col.D[j + 1] * Sj[j]
        r = imp.residual(x, u, ca.vec(xc), pk)
        Jr = ca.vertcat(*Sj, ca.horzcat(ca.MX(nu, nx), ca.MX.eye(nu)))
        c = ca.vertcat(*[xc[idx, j] for j in range(d)])
        Jc = ca.vertcat(*[Sj[j][idx, :] for j in range(d)])
        return ca.Function("linearization", [x, u, pk], [xf, dxf, r, Jr, c, Jc])

    def _exact_linearization(
        self, ocp: Ocp, step: ca.Function, col: CollocationScheme, imp: ImplicitStage, weights: np.ndarray
    ) -> ca.Function:
        """:meth:`_linearization` with the curvature: two more inputs, the gap multipliers ``pi``
        (13,) and the path multipliers ``nu`` (one per path constraint), and one more output, ``Hc``
        (17, 17), the Hessian in (x, u) of ``a' xc(x, u)`` with ``a = d(|r|^2_W + pi' xf + nu' c) /
        d xc`` held (``weights``: W of the collocation-point residuals, (13 d,)). The stage
        Lagrangian's exact Hessian is ``2 Jr' W Jr + Hc``: xf and c are linear in (x, xc), r affine
        in (xc, u). Differentiating G(x, xc(x, u), u) = 0 twice gives ``Hc = T' (d2 mu' G /
        d(xc, u)2) T`` with the adjoint ``G_xc' mu = -a`` and ``T = d(xc, u) / d(x, u)``; G is
        affine in x, so only the (xc, u) block of its Hessian is formed (f's second derivatives at
        each collocation point). Everything after the Newton solve but the product ``T' (...) T`` is
        one SX function, so that the sensitivities and the adjoint share one (symbolic, sparse) QR
        of G_xc: the 20 intervals of the DC preset take 0.69 ms, against 0.60 ms for
        :meth:`_linearization` without the curvature and 1.35 ms with a second QR for the adjoint
        (CasADi's ``qr`` linear solver, 19 µs per interval)."""
        nx, nu, d = ocp.nx, ocp.nu, self.degree
        idx = ocp.bounded_states.tolist()
        nb = len(idx)
        res = col.residual(ocp.dynamics.f, self.h)
        xs, us, xcs = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("xc", nx * d)
        pks, pis, nus = ca.SX.sym("p", 2 * nx + nu), ca.SX.sym("pi", nx), ca.SX.sym("nu", nb * d)
        G = ca.vec(res(xs, ca.reshape(xcs, nx, d), us)[0])
        qr = ca.qr_sparse(ca.jacobian(G, xcs))
        S = -ca.qr_solve(ca.jacobian(G, ca.vertcat(xs, us)), *qr, False)  # d xc / d(x, u)
        Sj = [S[j * nx : (j + 1) * nx, :] for j in range(d)]
        xcj = [xcs[j * nx : (j + 1) * nx] for j in range(d)]
        dxf = col.D[0] * ca.horzcat(ca.SX.eye(nx), ca.SX(nx, nu))
        for j in range(d):
            dxf += col.D[j + 1] * Sj[j]
        r = imp.residual(xs, us, xcs, pks)
        Jr = ca.vertcat(*Sj, ca.horzcat(ca.SX(nu, nx), ca.SX.eye(nu)))
        c = ca.vertcat(*[xcj[j][idx] for j in range(d)])
        Jc = ca.vertcat(*[Sj[j][idx, :] for j in range(d)])
        E = np.zeros((nx, nb))  # scatters one point's path multipliers onto its bounded rows
        E[idx, range(nb)] = 1.0
        a = ca.vertcat(
            *[
                2 * ca.DM(weights[j * nx : (j + 1) * nx]) * r[j * nx : (j + 1) * nx]
                + col.D[j + 1] * pis
                + ca.mtimes(ca.DM(E), nus[j * nb : (j + 1) * nb])
                for j in range(d)
            ]
        )
        mu = -ca.qr_solve(a, *qr, True)
        mus = ca.SX.sym("mu", nx * d)
        HG = ca.hessian(ca.dot(mus, G), ca.vertcat(xcs, us))[0]
        HG = ca.Function("collocation_hessian", [xs, xcs, us, mus], [HG])(xs, xcs, us, mu)
        outs = [dxf, r, Jr, c, Jc, S, HG]
        sens = ca.Function("collocation_sensitivities", [xs, xcs, us, pks, pis, nus], outs)
        x, u, pk = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", 2 * nx + nu)
        pi, nuc = ca.MX.sym("pi", nx), ca.MX.sym("nu", nb * d)
        xf, xc = step(x, u)
        dxf, r, Jr, c, Jc, S, HG = sens(x, ca.vec(xc), u, pk, pi, nuc)
        T = ca.vertcat(S, ca.horzcat(ca.MX(nu, nx), ca.MX.eye(nu)))  # d(xc, u) / d(x, u)
        Hc = ca.mtimes([T.T, HG, T])
        return ca.Function("linearization_exact", [x, u, pk, pi, nuc], [xf, dxf, r, Jr, c, Jc, Hc])
