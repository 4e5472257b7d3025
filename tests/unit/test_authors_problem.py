"""The report's authors' problem: its cost quadratures, input reference, stop rule and summary metrics."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from crazympc.controller import ControlStep, InputSource
from crazympc.dynamics import Dynamics, hover_state
from crazympc.errors import ConfigError
from crazympc.ocp import CostQuadrature, CostScaling, Ocp
from crazympc.params import load_params
from crazympc.sim.closed_loop import ClosedLoopResult, LoopOptions, StopRule, _Stop
from crazympc.sim.prediction import PredictionPlant
from crazympc.transcription import DirectCollocation, MultipleShooting
from crazympc.transcription.multiple_shooting import rk4_cost, rk4_cost_weights

Q = np.array([120.0, 100.0, 100.0, 1e-2, 1e-2, 1e-2, 1e-2, 0.7, 1.0, 4.0, 0.1, 0.1, 0.1])


def _ocp(**kw) -> Ocp:
    dyn = Dynamics(load_params("authors"))
    inf = np.inf
    x_max = np.r_[1.0, 1.0, 1.5, [inf] * 4, [2.5] * 3, [10.0] * 3]
    x_min = np.r_[-1.0, -1.0, 0.0, [-inf] * 4, [-2.5] * 3, [-10.0] * 3]
    return Ocp(dyn, Q, np.full(4, 0.06), 50 * Q, x_min, x_max, dyn.u_min, dyn.u_max, **kw)


def _point(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = hover_state((0.1, -0.2, 0.3))
    x[7:] = rng.normal(0.0, 0.5, 6)
    return x, np.array([15.0, 17.0, 16.0, 18.5])


def test_authors_params_are_the_corrected_values_with_their_mass_and_gravity():
    ours, theirs = load_params("seed_corrected"), load_params("authors")
    assert (theirs.mass, theirs.gravity) == (0.035, 9.8066)
    for name in ("arm_length", "inertia_xx", "inertia_zz", "thrust_coefficient", "torque_coefficient"):
        assert getattr(theirs, name) == getattr(ours, name)


def test_rk4_quadrature_is_the_integral_of_l_along_the_rk4_substeps():
    """The quadrature state integrated by the same RK4 equals a fine integration of l along the
    interval (to RK4's accuracy), and exactly the k1..k4-weighted sum of l at the stage states."""
    ocp = _ocp(u_ref=np.full(4, 18.175))
    h, M = 0.1, 2
    x, u = _point()
    xr, ur = hover_state((-0.5, 0.5, 0.5)), np.full(4, 18.175)
    xf, l_mean, _ = rk4_cost(ocp, h, M)(x, u, xr, xr, ur)
    # Fine: l along the exact trajectory (many RK4 steps), trapezoid in time.
    n = 2000
    step = ocp.dynamics.f
    xs, ls = x.copy(), []
    l = ocp.stage_cost()
    for _ in range(n):
        ls.append(float(l(xs, u, xr, ur)))
        dt = h / n
        k1 = np.asarray(step(xs, u)).ravel()
        k2 = np.asarray(step(xs + dt / 2 * k1, u)).ravel()
        k3 = np.asarray(step(xs + dt / 2 * k2, u)).ravel()
        k4 = np.asarray(step(xs + dt * k3, u)).ravel()
        xs = xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    ls.append(float(l(xs, u, xr, ur)))
    fine = np.trapezoid(ls, dx=h / n)
    assert h * float(l_mean) == pytest.approx(fine, rel=1e-4)
    assert np.allclose(np.asarray(xf).ravel(), np.asarray(MultipleShooting(20, h, M).step_map(ocp)(x, u)).ravel())


def test_rk4_quadrature_of_a_linear_in_time_cost_is_exact():
    """Analytic case: without dynamics (u at the hover input, at rest) l is constant in the state,
    and with a reference moving linearly the RK4 quadrature integrates (p - p_ref(t))^2 exactly."""
    ocp = _ocp()
    x = hover_state((0.0, 0.0, 0.5))
    u = ocp.dynamics.hover_input()
    xr0, xr1 = x.copy(), x.copy()
    xr1[0] = 0.3  # p_ref,x = 0.3 tau: the mean of 120 (0.3 tau)^2 over tau in [0, 1] is 120 * 0.09 / 3
    _, l_mean, _ = rk4_cost(ocp, 0.1, 2)(x, u, xr0, xr1, u)
    assert float(l_mean) == pytest.approx(120 * 0.09 / 3, rel=1e-9)


def test_rk4_quadrature_residual_reproduces_the_cost():
    ocp = _ocp()
    x, u = _point(1)
    xr, ur = hover_state((-0.5, 0.5, 0.5)), np.full(4, 18.175)
    _, l_mean, r = rk4_cost(ocp, 0.1, 2)(x, u, xr, xr, ur)
    r = np.asarray(r).ravel()
    assert float(r @ (rk4_cost_weights(ocp, 2) * r)) == pytest.approx(float(l_mean), rel=1e-12)


def _objective(nlp, x0, x_ref, w_seed=2):
    rng = np.random.default_rng(w_seed)
    w = nlp.initial_guess(x0) + rng.normal(0.0, 0.05, nlp.w_layout.size)
    f = ca.Function("f", [nlp.w, nlp.p], [nlp.f])
    return float(f(w, nlp.parameters(x0, x_ref))), w


def test_dms_integral_cost_in_the_nlp_is_the_sum_of_the_interval_quadratures():
    ocp = _ocp(cost_scaling=CostScaling.PER_SECOND, cost_quadrature=CostQuadrature.INTEGRAL, u_ref=np.full(4, 18.175))
    tr = MultipleShooting(N=20, h=0.1, substeps=2)
    nlp = tr.transcribe(ocp)
    x0, xr = hover_state((0.0, 0.0, 0.0)), hover_state((-0.5, 0.5, 0.5))
    f, w = _objective(nlp, x0, xr)
    X, U = nlp.w_layout.get(w, "x"), nlp.w_layout.get(w, "u")
    q = rk4_cost(ocp, 0.1, 2)
    ur = np.full(4, 18.175)
    hand = sum(0.1 * float(q(X[k], U[k], xr, xr, ur)[1]) for k in range(20))
    hand += float(ocp.terminal_cost()(X[20], xr))
    assert f == pytest.approx(hand, rel=1e-12)


def test_dc_quadrature_uses_the_collocation_points_only():
    """sum_k sum_j h B_j l(x_cj, u_k) + E(x_N): the nodes x_0..x_{N-1} enter no stage cost."""
    ocp = _ocp(cost_scaling=CostScaling.PER_SECOND, cost_quadrature=CostQuadrature.INTEGRAL, u_ref=np.full(4, 18.175))
    tr = DirectCollocation(N=20, h=0.1, degree=2)
    nlp = tr.transcribe(ocp)
    x0, xr = hover_state((0.0, 0.0, 0.0)), hover_state((-0.5, 0.5, 0.5))
    f, w = _objective(nlp, x0, xr)
    X, U, XC = (nlp.w_layout.get(w, n) for n in ("x", "u", "xc"))
    l, B, ur = ocp.stage_cost(), tr.collocation.B, np.full(4, 18.175)
    hand = sum(0.1 * B[j] * float(l(XC[k][:, j], U[k], xr, ur)) for k in range(20) for j in range(2))
    hand += float(ocp.terminal_cost()(X[20], xr))
    assert f == pytest.approx(hand, rel=1e-12)
    node = DirectCollocation(N=20, h=0.1, degree=2).transcribe(_ocp(cost_scaling=CostScaling.PER_SECOND, u_ref=ur))
    assert _objective(node, x0, xr)[0] == pytest.approx(f, rel=0, abs=0)  # integral = node for collocation


@pytest.mark.parametrize("method", [MultipleShooting(N=20, h=0.05), DirectCollocation(N=20, h=0.05, degree=2)])
def test_node_cost_objective_is_unchanged(method):
    """The default cost is today's: at a fixed point, the same objective as the hand-written node sum."""
    ocp = _ocp()
    nlp = method.transcribe(ocp)
    x0, xr = hover_state((0.0, 0.0, 0.0)), hover_state((-0.5, 0.5, 0.5))
    f, w = _objective(nlp, x0, xr)
    l, uh = ocp.stage_cost(), ocp.dynamics.hover_input()
    X, U = nlp.w_layout.get(w, "x"), nlp.w_layout.get(w, "u")
    if isinstance(method, MultipleShooting):
        hand = sum(float(l(X[k], U[k], xr, uh)) for k in range(20))
    else:
        XC, B = nlp.w_layout.get(w, "xc"), method.collocation.B
        hand = sum(B[j] * float(l(XC[k][:, j], U[k], xr, uh)) for k in range(20) for j in range(2))
    assert f == pytest.approx(hand + float(ocp.terminal_cost()(X[20], xr)), rel=1e-12)


def test_fixed_input_reference_is_the_default_parameter():
    ocp = _ocp(u_ref=np.full(4, 18.175))
    nlp = MultipleShooting(N=5, h=0.1).transcribe(ocp)
    p = nlp.parameters(hover_state((0, 0, 0)), hover_state((0, 0, 0.5)))
    assert np.all(nlp.p_layout.get(p, "u_ref") == 18.175)
    hover = MultipleShooting(N=5, h=0.1).transcribe(_ocp())
    p = hover.parameters(hover_state((0, 0, 0)), hover_state((0, 0, 0.5)))
    assert np.allclose(hover.p_layout.get(p, "u_ref"), hover.ocp.dynamics.hover_input())
    with pytest.raises(ConfigError, match=r"ocp.u_ref .* is outside the input bounds"):
        _ocp(u_ref=np.full(4, 30.0))


def _steps(deviations: list[float], opts: LoopOptions) -> tuple[int, int | None]:
    """(steps run, converged_in) of the stop rule on a given deviation sequence (deviation[0]: x0)."""
    stop = _Stop(opts, 0.1, deviations[0])
    for k in range(len(deviations) - 1):
        if stop.before(k, deviations[k]):
            return k, stop.fired_at
        stop.after(k + 1, deviations[k + 1])
    return len(deviations) - 1, None


def test_count_rule_counts_start_states_not_necessarily_consecutive_and_stops_after_the_solve():
    opts = LoopOptions(tol=0.01, max_time=100.0, stop_rule=StopRule.COUNT, stop_count=3)
    # States 0..: below tol at 2, 3, (4 out), 5, 6 -> the step starting at state 6 is the 4th > 3: 7 steps.
    dev = [1.0, 0.5, 0.005, 0.005, 0.02, 0.005, 0.005, 0.005, 0.005, 0.005]
    assert _steps(dev, opts) == (7, 7)
    with pytest.raises(ConfigError, match=r"task.hold_time = 1 s needs task.stop_rule = 'tolerance'"):
        LoopOptions(hold_time=1.0, stop_rule=StopRule.COUNT)
    with pytest.raises(ConfigError, match=r"task.stop_rule must be one of"):
        LoopOptions(stop_rule="sometimes")


def test_tolerance_rule_is_algorithm_1():
    opts = LoopOptions(tol=0.01, max_time=100.0)
    assert _steps([1.0, 0.5, 0.005, 0.005], opts)[0] == 2


def test_solves_to_and_the_authors_average():
    res = ClosedLoopResult(h=0.1, x_ref=np.zeros(13), tol=0.01)
    res.deviation = [1.0, 0.2, 0.04, 0.03, 0.009, 0.02]
    res.u = [np.zeros(4)] * 5
    res.t_wall, res.t_prepare = [0.1, 0.02, 0.02, 0.02, 0.04], [0.0] * 5
    assert (res.solves_to(0.05), res.solves_to(0.01), res.solves_to(0.001)) == (2, 4, None)
    assert res.authors_average_ms() == pytest.approx(1e3 * 0.2 / 6)


def test_prediction_plant_takes_node_1_of_a_successful_solve_and_integrates_after_a_failure():
    ocp = _ocp()
    tr = MultipleShooting(N=20, h=0.1, substeps=2)
    plant = PredictionPlant(tr.step_map(ocp), 0.1)
    x, u = _point(3)
    plan = np.zeros((21, 13))
    plan[1] = hover_state((0.3, 0.2, 0.1))

    class _Sol:
        x = plan

    ok = ControlStep(u, InputSource.SOLUTION, _Sol(), 1, 0.0, 0.0)
    assert np.array_equal(plant.next_state(x, ok), plan[1])
    failed = ControlStep(u, InputSource.PREVIOUS_PLAN, _Sol(), 2, 0.0, 0.0)
    expected = np.asarray(tr.step_map(ocp)(x, u)).ravel()
    assert np.array_equal(plant.next_state(x, failed), expected)
