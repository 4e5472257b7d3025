"""The per-stage CasADi functions the compiled glue (``c/ocp_sqp.c``) calls.

For a shooting NLP each stage is linearised by one generated function, ``stage_qp`` (the dynamics'
Jacobians and gap, the Gauss-Newton Hessian and gradient of the cost residuals, the path constraints
and, with the exact Hessian, the curvature apart), plus ``term_qp`` (the terminal cost) and
``first_check`` (the nonlinear successor the RTI correction checks; that correction's Gauss-Newton
step is the glue's own C, ``c/cmpc_project.h``). Condensed collocation with the Gauss-Newton Hessian
gives instead the pieces of an implicit interval (``irk_*``, ``stage_post``) around which the glue
runs its own Newton solve (``c/ocp_irk.c``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from crazympc.errors import ConfigError
from crazympc.solvers.sqp_options import Hessian
from crazympc.transcription.base import Nlp, ShootingStructure


def uses_implicit(st: ShootingStructure, hessian: Hessian) -> bool:
    """Whether the glue solves the stage's implicit integrator itself (condensed collocation with the
    Gauss-Newton Hessian; the exact Hessian's curvature is formed through ``linearization``)."""
    return st.implicit is not None and hessian == Hessian.GAUSS_NEWTON


def implicit_functions(nlp: Nlp) -> list[ca.Function]:
    """The pieces of an implicit stage the glue evaluates around its Newton solve (see
    ``c/ocp_sqp.c``): ``irk_guess``, ``irk_newton`` (G and its z-Jacobian), ``irk_sens`` (its
    (x, u)-Jacobian), ``stage_post`` (the QP data from z and ``S = dz/d(x, u)`` by the chain rule,
    the cost as the weighted residual ``sqrt(2 W) r`` and its Jacobian, whose Gram matrix, the
    Gauss-Newton Hessian, the glue forms with BLASFEO) and ``irk_out``.

    Raises:
        ConfigError: the successor, cost residual or path constraints are not affine in z.
    """
    st, imp = nlp.shooting, nlp.shooting.implicit
    nx, nu, nz = nlp.ocp.nx, nlp.ocp.nu, imp.nz
    x, u, xn, z = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("x_next", nx), ca.SX.sym("z", nz)
    pk, S = ca.SX.sym("p", 2 * nx + nu), ca.SX.sym("S", nz, nx + nu)
    w = ca.vertcat(x, u)
    G = imp.G(x, z, u)
    xf, r, c = imp.end(x, z), imp.residual(x, u, z, pk), imp.path(z)
    for name, e in (("successor", xf), ("cost residual", r), ("path constraints", c)):
        if ca.depends_on(ca.jacobian(e, z), z):
            raise ConfigError(f"the implicit stage's {name} must be affine in the collocation states")

    def total(e):  # d e / d(x, u) along z(x, u): e is affine in z
        return ca.jacobian(e, w) + ca.mtimes(ca.jacobian(e, z), S)

    scale = np.sqrt(2 * np.asarray(st.weights, dtype=float))
    dxf, Jc = total(xf), total(c)
    outs = [dxf[:, :nx], dxf[:, nx:], xf - xn, scale * total(r), scale * r, Jc[:, :nx], Jc[:, nx:], c]
    return [
        ca.Function("irk_guess", [x, u], [ca.densify(imp.guess(x, u))]),
        ca.Function("irk_newton", [x, z, u], [ca.densify(G), ca.densify(ca.jacobian(G, z))]),
        ca.Function("irk_sens", [x, z, u], [ca.densify(ca.jacobian(G, w))]),
        ca.Function("stage_post", [x, u, xn, pk, z, S], [ca.densify(o) for o in outs]),
        ca.Function("irk_out", [x, z], [ca.densify(xf), ca.densify(c)]),
    ]


def stage_functions(nlp: Nlp, hessian: Hessian = Hessian.GAUSS_NEWTON) -> list[ca.Function]:
    """``stage_qp`` and ``term_qp`` (see ``c/ocp_sqp.c``): SX when the stage functions expand to SX
    (multiple shooting), MX otherwise (condensed collocation's Newton solve). With the exact
    Hessian, ``stage_qp`` has a ninth output, the curvature ``Hc``, apart from ``2 J' W J``, and,
    when the NLP has path constraints, a sixth input, their multipliers ``nu``.

    The exact Hessian of stage k is that of the Lagrangian ``f + lam_g' g`` of the NLP, whose gap
    constraints ``x_{k+1} - F(x_k, u_k)`` have multipliers ``lam_g = -pi_k`` (HPIPM's ``pi``) and
    whose path constraints ``c(x_k, u_k)`` have ``lam_g = nu_k`` (HPIPM's ``lam_ug - lam_lg``): the
    cost's ``2 J' W J`` (exact for multiple shooting: the cost residuals are affine in (x, u)) plus
    ``sum_i pi_k,i d2 F_i / d(x, u)2 + sum_i nu_k,i d2 c_i / d(x, u)2``; for condensed collocation,
    whose residuals are affine in the collocation states but not in (x, u), the transcription's
    ``exact_linearization`` gives all of the curvature beyond ``2 J' W J`` through the adjoint of
    its Newton solve.

    Raises:
        ConfigError: the exact Hessian on a transcription that gives neither an explicit F nor
            its curvature.
    """
    st = nlp.shooting
    nx, nu = nlp.ocp.nx, nlp.ocp.nu
    xs, xrs = ca.SX.sym("x", nx), ca.SX.sym("x_ref", nx)
    WN = ca.DM(st.terminal_weights)
    term = ca.Function("term_qp", [xs, xrs], [ca.densify(ca.diag(2 * WN)), ca.densify(2 * WN * (xs - xrs))])
    if uses_implicit(st, hessian):
        return [*implicit_functions(nlp), term]
    expands = all(f.is_a("SXFunction") for f in (st.F, st.residual))
    exact = hessian == Hessian.EXACT
    if exact and (st.exact_linearization is None if st.linearization is not None else not expands):
        raise ConfigError(
            f"solver.hessian = 'exact' needs second derivatives of the dynamics (an explicit integrator, "
            f"or the curvature of an implicit one); the {nlp.description} gives neither: "
            "use solver.hessian = 'gauss-newton'"
        )
    sym = ca.SX if expands else ca.MX
    nc = 0 if st.path is None else st.path.size1_out(0)
    x, u, xn = sym.sym("x", nx), sym.sym("u", nu), sym.sym("x_next", nx)
    pk = sym.sym("p", 2 * nx + nu)
    pi = sym.sym("pi", nx)
    lam_c = sym.sym("nu", nc)
    W = ca.DM(st.weights)
    Hc = None
    if st.linearization is not None and exact:
        xf, dF, r, Jr, c, Jc, Hc = st.exact_linearization(x, u, pk, pi, lam_c)
    elif st.linearization is not None:
        xf, dF, r, Jr, c, Jc = st.linearization(x, u, pk)
    if st.linearization is not None:
        A, B = dF[:, :nx], dF[:, nx:]
        C, D = Jc[:, :nx], Jc[:, nx:]
    else:
        z = ca.vertcat(x, u)
        xf = st.F(x, u)
        r = st.residual(x, u, pk)
        Jr = ca.jacobian(r, z)
        A, B = ca.jacobian(xf, x), ca.jacobian(xf, u)
        if st.path is not None:
            c = st.path(x, u)
            C, D = ca.jacobian(c, x), ca.jacobian(c, u)
        else:
            c, C, D = sym(0, 1), sym(0, nx), sym(0, nu)
    H = 2 * ca.mtimes(Jr.T, ca.mtimes(ca.diag(W), Jr))
    g = 2 * ca.mtimes(Jr.T, W * r)
    outs = [A, B, xf - xn, H, g, C, D, c]
    if exact:  # the curvature apart: the glue forms H + theta Hc (theta < 1: the fallback)
        if Hc is None:
            lag = ca.dot(pi, xf) + ca.dot(lam_c, c) if nc else ca.dot(pi, xf)
            Hc = ca.hessian(lag, ca.vertcat(x, u))[0]
        outs.append(Hc)
    ins = [x, u, xn, pk, pi, lam_c] if exact and nc else [x, u, xn, pk, pi]
    stage = ca.Function("stage_qp", ins, [ca.densify(o) for o in outs])
    if st.successor is not None:
        x_next, c_next = st.successor(x, u)
    else:
        x_next, c_next = st.F(x, u), st.path(x, u) if st.path is not None else sym(0, 1)
    check = ca.Function("first_check", [x, u], [ca.densify(x_next), ca.densify(c_next)])
    return [stage, term, check]


def library_name(nlp: Nlp) -> str:
    return f"sqp_{nlp.method}{'c' if nlp.shooting and nlp.shooting.path is not None else ''}_N{nlp.N}"
