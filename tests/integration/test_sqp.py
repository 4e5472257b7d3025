"""Structured SQP and RTI on HPIPM: agreement with IPOPT, failure handling, closed-loop quality."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.controller import ControllerOptions, InputSource, NmpcController
from crazympc.dynamics import hover_state
from crazympc.errors import ConfigError
from crazympc.runner import simulate
from crazympc.solvers import (
    ColdStart,
    CompileOptions,
    Hessian,
    HpipmBuild,
    HpipmMode,
    IpoptOptions,
    IpoptSolver,
    RtiSolver,
    SqpOptions,
    SqpSolver,
)
from crazympc.solvers.hpipm_qp import LINEARISATION_FAILED, HpipmOcpQp
from crazympc.transcription import DirectCollocation, MultipleShooting
from tests.conftest import seed_ocp

X0, X_REF = hover_state((0.0, 0.0, 0.0)), hover_state((-0.5, 0.5, 0.5))


@pytest.fixture(scope="module")
def cache():
    """The default compile cache, shared with the other tests and workers: its keys cover the code."""
    return CompileOptions()


@pytest.mark.parametrize("soft", [False, True])
def test_sqp_agrees_with_ipopt_on_primal_and_dual(seed_dynamics, cache, soft):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics, soft=soft))
    p = nlp.parameters(X0, X_REF)
    ref = IpoptSolver(nlp, IpoptOptions(tol=1e-10)).solve(p, nlp.initial_guess(X0))
    sol = SqpSolver(nlp, SqpOptions(compile=cache)).solve(p, nlp.initial_guess(X0))
    assert ref.success and sol.success
    # Gauss-Newton SQP converges linearly; at its step tolerance 1e-7 it agrees with IPOPT to:
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-5)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)
    lam_ref, lam = nlp.g_layout.get(ref.lam_g, "gap"), nlp.g_layout.get(sol.lam_g, "gap")
    np.testing.assert_allclose(lam, lam_ref, atol=1e-5 * np.abs(lam_ref).max())
    assert sol.max_violation < 1e-8


def test_every_choice_is_an_enum_given_by_its_value():
    opts = SqpOptions(hessian="exact", qp_mode="auto", cold_start="sqp", hpipm="casadi")
    assert opts.hessian is Hessian.EXACT and opts.cold_start is ColdStart.SQP and opts.hpipm is HpipmBuild.CASADI
    assert (opts.qp_mode, opts.qp_endgame) == (HpipmMode.SPEED_ABS, HpipmMode.ROBUST)  # auto, resolved
    assert SqpOptions(qp_endgame="robust").qp_endgame is HpipmMode.ROBUST
    for field, value, allowed in (
        ("hessian", "bfgs", "['gauss-newton', 'exact']"),
        ("qp_mode", "fastest", "['auto', 'speed_abs', 'speed', 'balance', 'robust']"),
        ("qp_endgame", "fastest", "['auto', 'speed_abs', 'speed', 'balance', 'robust']"),
        ("cold_start", "osqp", "['ipopt', 'sqp']"),
        ("hpipm", "openblas", "['auto', 'casadi', 'acados']"),
    ):
        with pytest.raises(ConfigError) as err:
            SqpOptions(**{field: value})
        assert str(err.value) == f"solver.{field} must be one of {allowed}, got {value!r}"


def test_sqp_needs_a_shooting_form(seed_dynamics, cache):
    nlp = DirectCollocation(N=5, h=0.05).transcribe(seed_ocp(seed_dynamics))
    with pytest.raises(ConfigError, match="need a shooting form"):
        SqpSolver(nlp, SqpOptions(compile=cache))


def test_rti_takes_one_qp_per_step_after_a_converged_first_solve(seed_dynamics, cache):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    ctrl = NmpcController(nlp, RtiSolver(nlp, SqpOptions(compile=cache)))
    first = ctrl.step(X0, X_REF)
    assert first.solution.iterations > 1 and first.t_prepare > 0
    second = ctrl.step(X0, X_REF)
    assert second.solution.iterations == 1 and second.success


class FailingQp:
    """Wraps an RTI solver; its feedback QP reports failure on chosen calls."""

    def __init__(self, inner, fail_calls):
        self.inner, self.fail_calls, self.calls, self.name = inner, set(fail_calls), 0, "failing-rti"

    def prepare(self, w, p, lam_g=None):
        return self.inner.prepare(w, p, lam_g)

    def solve(self, *args, **kw):
        sol = self.inner.solve(*args, **kw)
        self.calls += 1
        if self.calls in self.fail_calls:
            return dataclasses.replace(sol, success=False, status="QP_Max_Iterations")
        return sol


def test_a_failed_rti_qp_is_not_applied(seed_dynamics, cache):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    ctrl = NmpcController(
        nlp, FailingQp(RtiSolver(nlp, SqpOptions(compile=cache)), {2}), ControllerOptions(retry_cold=False)
    )
    plan = ctrl.step(X0, X_REF).solution.u
    step = ctrl.step(X0, X_REF)
    assert step.source is InputSource.PREVIOUS_PLAN
    np.testing.assert_array_equal(step.u, plan[1])


def test_rti_on_an_infeasible_qp_reports_failure(seed_dynamics, cache):
    # Falling at 3.5 m/s with a 3 m/s hard bound 0.01 s ahead: the QP is infeasible.
    nlp = MultipleShooting(N=10, h=0.01).transcribe(seed_ocp(seed_dynamics))
    x0 = hover_state((0, 0, 0.5))
    x0[9] = -3.5
    sol = RtiSolver(nlp, SqpOptions(compile=cache, max_iter=5)).solve(nlp.parameters(x0, x0), nlp.initial_guess(x0))
    # IPOPT's cold start finds the NLP infeasible, then the QP itself cannot be solved (HPIPM stops at
    # its minimum step or its iteration limit): a QP failure, not an SQP iteration limit
    assert not sol.success and sol.status in {"QP_Min_Step", "QP_Max_Iterations"}, sol.status


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["rti", "sqp"])
def test_fast_backends_reach_the_setpoint_in_as_many_steps_as_ipopt(backend, tmp_path):
    base = ["task.hold_time=1.0", f"solver.cache_dir='{tmp_path}'"]
    ref = simulate(load_config("dms", "setpoint", "fair", overrides=base)).summary()
    run = simulate(load_config("dms", "setpoint", "fair", overrides=[*base, f"solver.backend={backend}"])).summary()
    assert run["failures"] == 0 and run["held"]
    assert abs(run["steps_to_converge"] - ref["steps_to_converge"]) <= 2


@pytest.mark.slow
def test_sqp_on_condensed_collocation_agrees_with_ipopt_on_full_collocation(seed_dynamics, cache):
    ocp = seed_ocp(seed_dynamics)
    full = DirectCollocation(N=20, h=0.05).transcribe(ocp)
    ref = IpoptSolver(full, IpoptOptions(tol=1e-10)).solve(full.parameters(X0, X_REF), full.initial_guess(X0))
    cond = DirectCollocation(N=20, h=0.05, condensed=True).transcribe(ocp)
    sol = SqpSolver(cond, SqpOptions(compile=cache)).solve(cond.parameters(X0, X_REF), cond.initial_guess(X0))
    assert ref.success and sol.success
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-5)


def test_exact_hessian_sqp_agrees_with_ipopt_and_needs_second_derivatives(seed_dynamics, cache):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    p = nlp.parameters(X0, hover_state((0.1, -0.1, 0.1)))
    ref = IpoptSolver(nlp, IpoptOptions(tol=1e-10)).solve(p, nlp.initial_guess(X0))
    opts = SqpOptions(compile=cache, hessian="exact", cold_start="sqp", tol=1e-9, max_iter=200)
    sol = SqpSolver(nlp, opts).solve(p, nlp.initial_guess(X0))
    assert ref.success and sol.success
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-5)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)
    lam_ref, lam = nlp.g_layout.get(ref.lam_g, "gap"), nlp.g_layout.get(sol.lam_g, "gap")
    np.testing.assert_allclose(lam, lam_ref, atol=1e-5 * np.abs(lam_ref).max())
    # A shooting structure with an implicit integrator but without its curvature:
    cond = DirectCollocation(N=5, h=0.05, condensed=True).transcribe(seed_ocp(seed_dynamics))
    cond = dataclasses.replace(cond, shooting=dataclasses.replace(cond.shooting, exact_linearization=None))
    with pytest.raises(ConfigError, match="needs second derivatives of the dynamics"):
        SqpSolver(cond, dataclasses.replace(opts, cold_start="ipopt"))
    with pytest.raises(ConfigError, match=r"solver\.hessian must be"):
        SqpOptions(hessian="bfgs")


def test_condensed_collocation_curvature_is_the_hessian_of_the_stage_lagrangian(seed_dynamics):
    # The exact Hessian 2 Jr' W Jr + Hc against central differences of the stage Lagrangian's
    # gradient Jr' 2 W r + dxf' pi + Jc' nu (first derivatives only), at a point off hover with
    # arbitrary multipliers: Hc carries the curvature of the residuals, end state and path
    # constraints through the Newton solve.
    ocp = seed_ocp(seed_dynamics)
    st = DirectCollocation(N=5, h=0.05, condensed=True).transcribe(ocp).shooting
    rng = np.random.default_rng(0)
    x = hover_state((0.1, 0.2, 0.3))
    x[7:13] += rng.normal(0.0, 0.3, 6)
    u = seed_dynamics.hover_input() * (1 + 0.1 * rng.normal(size=4))
    pk = np.r_[X_REF, X_REF, seed_dynamics.hover_input()]
    pi, nu = rng.normal(size=13), rng.normal(size=st.path.size1_out(0))

    def gradient(w):
        _, dxf, r, Jr, _, Jc = (np.array(v) for v in st.linearization(w[:13], w[13:], pk))
        return Jr.T @ (2 * st.weights * r.ravel()) + dxf.T @ pi + Jc.T @ nu

    out = [np.array(v) for v in st.exact_linearization(x, u, pk, pi, nu)]
    for a, b in zip(out[:6], st.linearization(x, u, pk), strict=True):
        np.testing.assert_allclose(a, np.array(b), atol=1e-12 * max(1.0, np.abs(a).max()))  # the same, plus Hc
    Jr, Hc = out[3], out[6]
    H = 2 * Jr.T @ np.diag(st.weights) @ Jr + Hc
    w, eps = np.r_[x, u], 1e-6
    H_fd = np.column_stack([(gradient(w + eps * e) - gradient(w - eps * e)) / (2 * eps) for e in np.eye(17)])
    assert np.abs(Hc).max() > 1.0  # a real curvature, not rounding
    np.testing.assert_allclose(H, H_fd, atol=1e-6 * np.abs(H).max())
    np.testing.assert_allclose(Hc, Hc.T, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("soft", [False, True])
def test_exact_hessian_sqp_on_condensed_collocation_agrees_with_ipopt_on_full_collocation(seed_dynamics, cache, soft):
    # The 0.71 m step saturates the 0.5 rad/s rate bound at 88 collocation-point constraints (hard).
    ocp = seed_ocp(seed_dynamics, soft=soft)
    full = DirectCollocation(N=20, h=0.05).transcribe(ocp)
    ref = IpoptSolver(full, IpoptOptions(tol=1e-10)).solve(full.parameters(X0, X_REF), full.initial_guess(X0))
    cond = DirectCollocation(N=20, h=0.05, condensed=True).transcribe(ocp)
    p, guess = cond.parameters(X0, X_REF), cond.initial_guess(X0)
    opts = SqpOptions(compile=cache, hessian="exact", cold_start="sqp", max_iter=100)
    exact = SqpSolver(cond, opts)
    sol = exact.solve(p, guess)
    gn = SqpSolver(cond, dataclasses.replace(opts, hessian="gauss-newton")).solve(p, guess)
    assert ref.success and sol.success and gn.success
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-5)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)
    # Saturated rates at a node and at both collocation points of the interval before it are
    # linearly dependent (x_k+1 = sum_r D_r Z_r, sum_r D_r = 1): the multipliers are not unique,
    # and the two solvers' differ by ~2e-4 of the largest (gap) and ~5 % (path).
    lam_ref, lam = full.g_layout.get(ref.lam_g, "continuity"), cond.g_layout.get(sol.lam_g, "gap")
    np.testing.assert_allclose(lam, lam_ref, atol=1e-3 * np.abs(lam_ref).max())
    nu = exact.qp.LAM_C.copy()  # the last QP's path multipliers (the iterate's after a full step)
    assert (np.abs(nu) > 1.0).sum() >= 20  # the path constraints are active: the nu plumbing is exercised
    if not soft:
        np.testing.assert_array_equal(cond.g_layout.get(sol.lam_g, "path"), nu)
        xc = full.w_layout.get(ref.lam_w, "xc")[:, ocp.bounded_states, :]  # (N, bounded, d)
        nu_ref = xc.transpose(0, 2, 1).reshape(cond.N, -1)  # point by point, like c
        np.testing.assert_allclose(nu, nu_ref, atol=0.1 * np.abs(nu_ref).max())
    # IPOPT's multipliers on the condensed NLP, loaded as a cold start does (hard: the path rows;
    # soft: the soft_upper + soft_lower rows of the collocation points), are the SQP's:
    cold = IpoptSolver(cond, IpoptOptions(tol=1e-10)).solve(p, guess)
    exact._load(cold.w, cold.lam_g)
    big = np.abs(nu) > 1e-2 * np.abs(nu).max()
    np.testing.assert_array_equal(np.sign(exact.qp.LAM_C[big]), np.sign(nu[big]))
    np.testing.assert_allclose(exact.qp.LAM_C, nu, atol=0.1 * np.abs(nu).max())
    # ... and the solution's lam_g gives them back (what the controller shifts to the next step):
    exact._load(sol.w, sol.lam_g)
    np.testing.assert_allclose(exact.qp.LAM_C, nu, atol=1e-12)
    # Newton-type convergence against Gauss-Newton's linear one (measured: 7 against 22):
    assert 2 * sol.iterations < gn.iterations


def _plant_excursion(correction, tmp_path):
    from crazympc.config import Method
    from crazympc.experiments.bench import backend_overrides, build_for_backend
    from crazympc.runner import build_plant, task_states
    from crazympc.sim.closed_loop import LoopOptions, run_closed_loop

    over = [*backend_overrides(Method.DMS, "rti"), f"solver.rti_correction={correction}"]
    over.append(f"solver.cache_dir='{tmp_path}'")
    cfg = load_config("dms", "setpoint", "fair", overrides=over)
    nlp, ctrl = build_for_backend(cfg, "rti")
    x0, x_ref = task_states(cfg)
    loop = run_closed_loop(ctrl, build_plant(cfg), x0, x_ref, LoopOptions(tol=cfg.task.tol, max_time=1.2))
    excursion = loop.bound_excursion(nlp.ocp.x_min, nlp.ocp.x_max)
    return excursion, ctrl.solver.corrections, loop.steps_to_converge


@pytest.mark.slow
def test_rti_correction_keeps_the_plant_inside_the_hard_bounds(tmp_path):
    # The QP bounds the linearised successor: with the 0.5 rad/s rate bound active the plant leaves
    # it by the linearisation error; the correction of the first input brings the nonlinear
    # successor back inside (to 1e-8), and the plant (the same model, finer steps) with it.
    without, none, steps_without = _plant_excursion(0, tmp_path)
    with_, corrected, steps_with = _plant_excursion(1e-8, tmp_path)
    assert without > 1e-5 and none == 0
    assert with_ < 1e-6 and corrected > 0
    assert steps_with == steps_without == 23


def test_threaded_preparation_gives_the_same_qp(seed_dynamics, cache):
    nlp = DirectCollocation(N=10, h=0.05, condensed=True).transcribe(seed_ocp(seed_dynamics))
    p = nlp.parameters(X0, X_REF)
    ref = IpoptSolver(nlp).solve(p, nlp.initial_guess(X0))
    out = []
    for threads in (1, 2):
        qp = HpipmOcpQp(nlp, SqpOptions(compile=cache, prepare_threads=threads))
        qp.set_parameters(p)
        qp.X[:], qp.U[:] = ref.x * 1.001, ref.u * 0.999  # the same point off the solution
        assert qp.prepare() and qp.feedback() == 0
        out.append((qp.dX.copy(), qp.dU.copy(), qp.stats[6]))
    (dx1, du1, gap1), (dx2, du2, gap2) = out
    assert gap1 == gap2 > 0  # a real step, not the solution
    np.testing.assert_array_equal(dx2, dx1)  # the stages are independent: bit for bit the same
    np.testing.assert_array_equal(du2, du1)
    with pytest.raises(ConfigError, match="prepare_threads must be 1 to 8"):
        SqpOptions(prepare_threads=0)


def test_the_glue_s_implicit_integrator_gives_the_qp_of_the_implicit_function_theorem(seed_dynamics, cache):
    # Condensed collocation with the Gauss-Newton Hessian: the glue solves the collocation equations
    # and their sensitivities itself (Newton, BLASFEO LU); the same QP as CasADi's linearisation
    # through its Newton solve (ShootingStructure.linearization), away from any solution.
    nlp = DirectCollocation(N=20, h=0.05, condensed=True).transcribe(seed_ocp(seed_dynamics))
    casadi_path = dataclasses.replace(nlp, shooting=dataclasses.replace(nlp.shooting, implicit=None))
    rng = np.random.default_rng(1)
    X = X0 + 0.05 * rng.standard_normal((21, 13))
    X[:, 10:] *= 0.2  # rates inside the 0.5 rad/s bound
    U = seed_dynamics.hover_input() + 0.5 * rng.standard_normal((20, 4))
    steps = []
    for problem in (nlp, casadi_path):
        qp = HpipmOcpQp(problem, SqpOptions(compile=cache))
        qp.set_parameters(problem.parameters(X0, X_REF))
        qp.X[:], qp.U[:], qp.x0[:] = X, U, X[0] + 0.01
        assert qp.prepare() and qp.feedback() == 0
        steps.append((qp.dX.copy(), qp.dU.copy(), qp.PI.copy(), qp.stats[6]))
    (dXa, dUa, PIa, gapa), (dXb, dUb, PIb, gapb) = steps
    assert gapa > 1.0  # far from a solution: the gaps are large
    np.testing.assert_allclose(gapa, gapb, rtol=1e-12)
    np.testing.assert_allclose(dXa, dXb, atol=1e-9)
    np.testing.assert_allclose(dUa, dUb, atol=1e-9)
    np.testing.assert_allclose(PIa, PIb, atol=1e-7 * np.abs(PIb).max())  # HPIPM solves to 1e-8
    # A state the Newton solve cannot handle fails the linearisation; it is reported, never solved.
    qp = HpipmOcpQp(nlp, SqpOptions(compile=cache))
    qp.set_parameters(nlp.parameters(X0, X_REF))
    qp.X[:], qp.U[:] = X, U
    qp.X[3, 7] = np.nan
    assert not qp.prepare()
    assert qp.step() == LINEARISATION_FAILED


@pytest.mark.slow
def test_exact_hessian_sqp_converges_at_every_step_on_the_report_s_grid(tmp_path):
    # h = 0.01 s with the rate bound active: the exact Hessian's QPs near a solution are ill-conditioned;
    # with qp_mode = auto (speed_abs, then robust once steps below 1e-3 stall: HPIPM stops on its
    # residuals) every step of the approach converges (speed_abs throughout, which stops on the barrier
    # parameter alone, left 5 of these 90 steps cycling at ~1e-5 until the iteration limit).
    from crazympc.config import Method
    from crazympc.experiments.bench import backend_overrides, build_for_backend
    from crazympc.runner import build_plant, task_states
    from crazympc.sim.closed_loop import LoopOptions, run_closed_loop

    over = [*backend_overrides(Method.DMS, "sqp-exact"), f"solver.cache_dir='{tmp_path}'"]
    cfg = load_config("dms", "setpoint", "paper", overrides=over)
    _, ctrl = build_for_backend(cfg, "sqp-exact")
    assert ctrl.solver.options.qp_mode is HpipmMode.SPEED_ABS
    assert ctrl.solver.options.qp_endgame is HpipmMode.ROBUST
    x0, x_ref = task_states(cfg)
    loop = run_closed_loop(ctrl, build_plant(cfg), x0, x_ref, LoopOptions(tol=cfg.task.tol, max_time=0.9))
    assert loop.steps == 90 and loop.failures == 0
    assert np.median(loop.iterations[1:]) <= 6


def test_a_qp_the_fast_preset_does_not_solve_is_solved_again_with_the_robust_one(seed_dynamics, cache):
    # speed_abs limited to 4 interior-point iterations does not solve the warm RTI QP (it takes ~8);
    # the same QP is solved again in the same call with the robust preset (its budget max(2 x 4, 50)),
    # so the step is the real-time iteration's, not a cold fallback. (With acados' HPIPM, speed_abs at
    # its 100-iteration limit does not solve the study's N = 40, h = 0.05 s warm QP: robust does, in 13.)
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    solver = RtiSolver(nlp, SqpOptions(compile=cache, qp_mode="speed_abs", qp_iter_max=4))
    ctrl = NmpcController(nlp, solver, ControllerOptions(retry_cold=False))
    ctrl.step(X0, X_REF)  # the cold start: IPOPT
    step = ctrl.step(X0, X_REF)
    assert step.success and step.solution.iterations == 1  # the warm RTI QP, not a cold retry
    assert solver.robust_retries == 1 and step.solution.qp_iterations > 4
