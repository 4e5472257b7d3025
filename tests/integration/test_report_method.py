"""The report's method as its authors ran it, checked against an independent re-implementation of
their loop; and its Opti form.

``_authors_loop`` below is written from the description of the authors' published code alone
(plain SX ``nlpsol``: variables ``[X0, U0, (Xc0), X1, ...]``, every bound in lbx/ubx including X0
and the collocation states, ``X0 - x0_hat = 0`` first in g, IPOPT ``max_iter = 3000`` and defaults
otherwise, the previous primal solution as the next guess, unshifted and without multipliers, and
the NLP's own predicted x1 as the next state). It shares with the project only the dynamics
function and the OCP's numbers; its references are parameters as the project's, and it writes its
expressions in the project's floating-point order (IPOPT's iteration count can turn on a rounding
difference of 1e-16 in a gradient). No test here times anything.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import crazympc
from crazympc import runner
from crazympc.baselines import AuthorsMethod, OptiReportMethod, build_report_method
from crazympc.config import load_config
from crazympc.controller import InputSource
from crazympc.errors import ConfigError
from crazympc.experiments.bench import build_for_backend
from crazympc.ocp import Ocp

STEPS = 5  # closed-loop steps compared (their loop: next state = the NLP's predicted x1)

#: Small problems of both transcriptions (N = 10): RK4 with 2 substeps, Gauss-Legendre and Radau.
PROBLEMS = {
    "dms-rk4x2": ("dms", ["transcription.N=10", "transcription.substeps=2"]),
    "dc-legendre2": ("dc", ["transcription.N=10"]),
    "dc-radau2": ("dc", ["transcription.N=10", "transcription.scheme='radau'"]),
}


def _problem(name: str):
    method, over = PROBLEMS[name]
    cfg = load_config(method, "setpoint", "fair", overrides=over)
    ocp = runner.build_ocp(cfg, runner.build_dynamics(cfg))
    nlp = runner.build_transcription(cfg).transcribe(ocp)
    x0, x_ref = runner.task_states(cfg)
    return cfg, ocp, nlp, x0, x_ref


def _authors_nlp(ocp: Ocp, method: str, N: int, h: float, M: int, d: int, scheme: str):
    """The authors' NLP, written out, with parameters ``(x0_hat, x_ref, u_ref)``: returns (solver,
    lbx, ubx, lbg (= ubg), the (state, rest) sizes of every stage's block)."""
    nx, nu, f = ocp.nx, ocp.nu, ocp.dynamics.f
    Q, R, QN = ca.DM(ocp.Q), ca.DM(ocp.R), ca.DM(ocp.QN)
    wgt = ocp.interval_weight(h)

    xs, us, xrs, urs = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("xr", nx), ca.SX.sym("ur", nu)
    dx, du = xs - xrs, us - urs
    stage_cost = ca.dot(dx, Q * dx) + ca.dot(du, R * du)
    L_fun = ca.Function("L", [xs, us, xrs, urs], [stage_cost])  # an SX Function, called on SX symbols
    x_hat, xr_p, ur_p = ca.SX.sym("x0_hat", nx), ca.SX.sym("x_ref", nx), ca.SX.sym("u_ref", nu)

    def L(x, u, xr=xr_p):
        return L_fun(x, u, xr, ur_p)

    tau = ca.collocation_points(d, scheme)
    C, D, B = (np.array(a) for a in ca.collocation_coeff(tau))
    X = ca.SX.sym("X0", nx)
    w, lbx, ubx, g, J, sizes = [X], [ocp.x_min], [ocp.x_max], [X - x_hat], 0, []
    for k in range(N):
        U = ca.SX.sym(f"U{k}", nu)
        w += [U]
        lbx += [ocp.u_min]
        ubx += [ocp.u_max]
        if method == "dms":
            xe, dt = X, h / M
            for _ in range(M):
                k1 = f(xe, U)
                k2 = f(xe + dt / 2 * k1, U)
                k3 = f(xe + dt / 2 * k2, U)
                k4 = f(xe + dt * k3, U)
                xe = xe + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            J += wgt * L(X, U)
            sizes.append((nx, nu))
        else:
            Xc = [ca.SX.sym(f"Xc{k}_{j}", nx) for j in range(d)]
            w += Xc
            lbx += [ocp.x_min] * d
            ubx += [ocp.x_max] * d
            Z, quad = ca.horzcat(X, *Xc), 0
            g.append(ca.vec(h * ca.horzcat(*[f(Xc[j], U) for j in range(d)]) - ca.mtimes(Z, ca.DM(C))))
            for j in range(d):
                # the configured problem's reference at the point, interpolated between the nodes (a
                # constant here), the quadrature summed before weighting, and the collocation equations
                # in matrix form: the same floating-point NLP, whose IPOPT iterations then agree exactly
                quad += B[j] * L(Xc[j], U, (1 - tau[j]) * xr_p + tau[j] * xr_p)
            J += wgt * quad
            xe = ca.mtimes(Z, ca.DM(D))
            sizes.append((nx, nu + d * nx))
        X = ca.SX.sym(f"X{k + 1}", nx)
        w += [X]
        lbx += [ocp.x_min]
        ubx += [ocp.x_max]
        g.append(X - xe)
    dN = X - xr_p
    J += ca.dot(dN, QN * dN)
    opts = {"ipopt.max_iter": 3000, "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
    problem = {"x": ca.vertcat(*w), "p": ca.vertcat(x_hat, xr_p, ur_p), "f": J, "g": ca.vertcat(*g)}
    solver = ca.nlpsol("authors", "ipopt", problem, opts)
    n_g = ca.vertcat(*g).numel()
    return solver, np.concatenate(lbx), np.concatenate(ubx), np.zeros(n_g), sizes


def _shifted(w: np.ndarray, nx: int, stage: int) -> np.ndarray:
    """Every stage's block (x_k with u_k and xc_k: ``stage`` entries) replaced by its successor's."""
    body, last = w[: len(w) - nx], w[len(w) - nx :]
    stages = body.reshape(-1, stage)
    out = np.vstack([stages[1:], stages[-1:]]).ravel()
    out[len(out) - stage : len(out) - stage + nx] = last  # x_{N-1} <- x_N
    return np.concatenate([out, last])


def _authors_loop(ocp, nlp, cfg, x0, x_ref, steps: int, shifted: bool = False):
    """Their loop: iterations and first inputs per step, the next state the NLP's predicted x1."""
    tr = cfg.transcription
    u_ref = ocp.dynamics.hover_input()
    solver, lbx, ubx, lbg, sizes = _authors_nlp(ocp, nlp.method, tr.N, tr.h, tr.substeps, tr.degree, str(tr.scheme))
    nx, stage = ocp.nx, sum(sizes[0])
    n_xc = (stage - nx - ocp.nu) // nx  # collocation points per interval (0 for shooting)
    guess = np.concatenate([*[np.r_[x0, u_ref, np.tile(x0, n_xc)] for _ in sizes], x0])
    x, iters, inputs = np.asarray(x0, dtype=float), [], []
    for _ in range(steps):
        out = solver(x0=guess, p=np.r_[x, x_ref, u_ref], lbx=lbx, ubx=ubx, lbg=lbg, ubg=lbg)
        assert solver.stats()["success"], solver.stats()["return_status"]
        w = np.asarray(out["x"]).ravel()
        iters.append(int(solver.stats()["iter_count"]))
        inputs.append(w[nx : nx + ocp.nu].copy())
        x = w[stage : stage + nx].copy()  # the predicted x1 is the next state
        guess = _shifted(w, nx, stage) if shifted else w
    return iters, np.array(inputs)


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_the_baseline_takes_the_authors_iterations_and_inputs_step_by_step(name: str) -> None:
    cfg, ocp, nlp, x0, x_ref = _problem(name)
    theirs, their_u = _authors_loop(ocp, nlp, cfg, x0, x_ref, STEPS)
    ctrl = build_report_method(nlp)
    assert isinstance(ctrl, AuthorsMethod)
    x, ours, our_u = x0, [], []
    for _ in range(STEPS):
        st = ctrl.step(x, x_ref)
        assert st.source is InputSource.SOLUTION and st.solves == 1
        ours.append(st.solution.iterations)
        our_u.append(st.u)
        x = st.solution.x[1]
    assert ours == theirs
    np.testing.assert_allclose(our_u, their_u, rtol=0, atol=1e-7)  # krpm
    assert ctrl.x0_projections == 0  # their own x1 is inside the box: nothing clipped
    assert len(ctrl.authors_times) == STEPS and all(t >= 0 for t in ctrl.authors_times)


def test_a_shifted_warm_start_takes_other_iterations_so_the_test_tells_them_apart() -> None:
    cfg, ocp, nlp, x0, x_ref = _problem("dms-rk4x2")
    unshifted, _ = _authors_loop(ocp, nlp, cfg, x0, x_ref, STEPS)
    shifted, _ = _authors_loop(ocp, nlp, cfg, x0, x_ref, STEPS, shifted=True)
    assert shifted[0] == unshifted[0]  # the same cold first solve
    assert any(s < u for s, u in zip(shifted, unshifted, strict=True))  # the shift saves iterations
    assert shifted != unshifted


@pytest.mark.parametrize("name", ["dms-rk4x2", "dc-legendre2"])
def test_the_nlpsol_and_opti_forms_reach_the_same_first_solution(name: str) -> None:
    _, _, nlp, x0, x_ref = _problem(name)
    faithful = build_report_method(nlp, "nlpsol").step(x0, x_ref).solution
    opti_ctrl = build_report_method(nlp, "opti")
    assert isinstance(opti_ctrl, OptiReportMethod)
    opti = opti_ctrl.step(x0, x_ref).solution
    assert faithful.success and opti.success
    cost = ca.Function("f", [nlp.w, nlp.p], [nlp.f])
    p = nlp.parameters(x0, x_ref)
    assert float(cost(faithful.w, p)) == pytest.approx(float(cost(opti.w, p)), rel=1e-7)
    np.testing.assert_allclose(faithful.u[0], opti.u[0], rtol=0, atol=1e-5)  # krpm; IPOPT tol 1e-8 on both
    np.testing.assert_allclose(faithful.x, opti.x, rtol=0, atol=1e-4)


def test_a_measured_state_just_outside_the_box_is_clipped_and_a_failed_solve_never_applied() -> None:
    _, ocp, nlp, x0, x_ref = _problem("dms-rk4x2")
    rate = ocp.x_max[10]
    ctrl = AuthorsMethod(nlp)
    first = ctrl.step(x0, x_ref)
    assert first.success
    outside = first.solution.x[1].copy()
    outside[10] = rate + 3e-7  # a finer plant lands here (model.md: "1e-7 outside a rate bound")
    clipped = ctrl.step(outside, x_ref)
    assert clipped.success and ctrl.x0_projections == 1
    np.testing.assert_allclose(clipped.solution.x[0][10], rate, rtol=0, atol=1e-9)
    # Unclipped, X0 in its box and X0 = x0_hat cannot both hold: IPOPT runs to its iteration limit
    # (the authors' 3000 take 20 s here; 200 end the same way).
    literal = AuthorsMethod(nlp, project_x0=False, max_iter=200)
    good = literal.step(x0, x_ref)
    failed = literal.step(outside, x_ref)
    assert not failed.solution.success and failed.source is InputSource.PREVIOUS_PLAN
    assert failed.solution.status == "Maximum_Iterations_Exceeded" and failed.solution.iterations == 200
    np.testing.assert_allclose(failed.u, good.solution.u[1])
    assert literal.x0_projections == 0


def test_forms_and_problems_the_report_method_cannot_take_are_named_errors() -> None:
    _, _, nlp, _, _ = _problem("dms-rk4x2")
    with pytest.raises(ConfigError, match=r"report method form 'acados' is unknown; allowed: \['nlpsol', 'opti'\]"):
        build_report_method(nlp, "acados")
    with pytest.raises(ConfigError, match=r"inline dynamics are an Opti-form variant"):
        build_report_method(nlp, "nlpsol", inline=True)
    soft = load_config("dms", "setpoint", "fair", overrides=["transcription.N=10", "ocp.soft=true"])
    soft_nlp = runner.build_transcription(soft).transcribe(runner.build_ocp(soft, runner.build_dynamics(soft)))
    with pytest.raises(ConfigError, match=r"hard state bounds only \(set ocp\.soft = false\)"):
        build_report_method(soft_nlp)
    cond = load_config("dc", "setpoint", "fair", overrides=["transcription.N=10", "transcription.condensed=true"])
    cond_nlp = runner.build_transcription(cond).transcribe(runner.build_ocp(cond, runner.build_dynamics(cond)))
    with pytest.raises(ConfigError, match=r"condensed\), legendre degree 2.*set transcription\.condensed = false"):
        build_report_method(cond_nlp)


AUTHORS_PRESET = Path(crazympc.__file__).parent / "data" / "configs" / "authors.toml"


@pytest.mark.slow
@pytest.mark.skipif(not AUTHORS_PRESET.exists(), reason="the authors preset is not in this tree")
@pytest.mark.parametrize(("method", "solves"), [("dms", (7, 10, 64)), ("dc", (8, 15, 66))])
def test_in_the_authors_configuration_and_loop_the_baseline_needs_the_solves_their_code_needs(method, solves):
    # their configuration, their loop (no plant: the next state is the NLP's x1), their stop rule
    cfg = load_config(method, "setpoint", "authors", overrides=["plant.kind='prediction'"])
    nlp, ctrl = build_for_backend(cfg, "baseline")
    loop = runner.run_task(cfg, ctrl, runner.build_plant(cfg), (nlp.ocp.x_min, nlp.ocp.x_max))
    summary = runner.RunResult(cfg, nlp.description, 0, 0, 0.0, loop, nlp.ocp.x_min, nlp.ocp.x_max).summary()
    got = (summary["solves_to_0.05m"], summary["solves_to_0.01m"], summary["converged_in_steps"])
    assert got == solves and loop.failures == 0 and ctrl.x0_projections == 0
