"""Closed-loop NMPC: both methods reach the set-point in the fair configuration, failures are never
applied, and the seed's own configuration is run as it is."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.controller import ControllerOptions, InputSource, NmpcController
from crazympc.dynamics import hover_state
from crazympc.errors import ConfigError
from crazympc.runner import simulate
from crazympc.sim.closed_loop import LoopOptions, run_closed_loop
from crazympc.sim.plant import Plant
from crazympc.solvers.ipopt import IpoptOptions, IpoptSolver
from crazympc.transcription import MultipleShooting
from tests.conftest import seed_ocp


@pytest.mark.slow
@pytest.mark.parametrize("method", ["dms", "dc"])
def test_fair_setpoint_is_reached_and_held_inside_the_box(method):
    cfg = load_config(method, "setpoint", "fair", overrides=["task.hold_time=1.0"])
    run = simulate(cfg)
    s = run.summary()
    assert s["failures"] == 0
    assert s["steps_to_converge"] is not None and s["steps_to_converge"] <= 40
    assert s["held"] and s["stopped"] == "reached and held"
    assert s["inside_box"]
    assert s["max_violation_applied"] < 1e-6
    assert run.loop.final_deviation <= 0.05
    np.testing.assert_allclose(run.loop.x[-1][:3], [-0.5, 0.5, 0.5], atol=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["dms", "dc"])
def test_perturbed_hover_recovers(method):
    run = simulate(load_config(method, "hover-perturbed", "fair"))
    lp = run.loop
    assert lp.failures == 0
    assert lp.deviation[0] > 0.15
    assert lp.final_deviation < 0.01
    assert run.summary()["inside_box"]


def test_hover_from_rest_stays_put():
    run = simulate(load_config("dms", "hover", "fair", overrides=["task.max_time=0.5"]))
    assert max(run.loop.deviation) < 1e-6
    assert run.loop.steps == 10


class FailingSolver:
    """Wraps a solver and reports failure on chosen calls (the solution is still returned)."""

    def __init__(self, inner, fail_calls):
        self.inner, self.fail_calls, self.calls, self.name = inner, set(fail_calls), 0, "failing"

    def solve(self, *args, **kw):
        sol = self.inner.solve(*args, **kw)
        self.calls += 1
        if self.calls in self.fail_calls:
            return dataclasses.replace(sol, success=False, status="Injected_Failure")
        return sol


def test_a_failed_solve_is_never_applied(seed_dynamics):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    solver = FailingSolver(IpoptSolver(nlp, IpoptOptions()), fail_calls={2, 3, 4})
    ctrl = NmpcController(nlp, solver, ControllerOptions(retry_cold=False))
    x, x_ref = hover_state((0, 0, 0.2)), hover_state((-0.5, 0.5, 0.5))
    first = ctrl.step(x, x_ref)
    assert first.source is InputSource.SOLUTION
    plan = first.solution.u
    for k in (1, 2, 3):
        step = ctrl.step(x, x_ref)
        assert step.source is InputSource.PREVIOUS_PLAN
        np.testing.assert_array_equal(step.u, plan[k])  # the old plan's next input, not the failed one
        assert not np.allclose(step.u, step.solution.u[0])
    assert ctrl.step(x, x_ref).source is InputSource.SOLUTION


class NanSolver(FailingSolver):
    """Reports success but returns NaN inputs on chosen calls (a broken solver or a NaN in the model)."""

    def solve(self, *args, **kw):
        sol = self.inner.solve(*args, **kw)
        self.calls += 1
        if self.calls in self.fail_calls:
            return dataclasses.replace(sol, w=np.full_like(sol.w, np.nan))
        return sol


def test_a_successful_solve_with_non_finite_inputs_is_never_applied(seed_dynamics):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    ctrl = NmpcController(nlp, NanSolver(IpoptSolver(nlp, IpoptOptions()), fail_calls={2}))
    x, x_ref = hover_state((0, 0, 0.2)), hover_state((-0.5, 0.5, 0.5))
    plan = ctrl.step(x, x_ref).solution.u
    step = ctrl.step(x, x_ref)
    assert step.source is InputSource.PREVIOUS_PLAN and not step.success
    assert np.isfinite(step.u).all() and "non-finite" in step.solution.status
    np.testing.assert_array_equal(step.u, plan[1])
    assert ctrl.step(x, x_ref).source is InputSource.SOLUTION  # recovers from a cold guess


def test_hover_fallback_once_the_plan_is_used_up(seed_dynamics):
    nlp = MultipleShooting(N=3, h=0.05).transcribe(seed_ocp(seed_dynamics))
    solver = FailingSolver(IpoptSolver(nlp), fail_calls=set(range(2, 100)))
    ctrl = NmpcController(nlp, solver, ControllerOptions(retry_cold=False))
    x, x_ref = hover_state((0, 0, 0.2)), hover_state((0, 0, 0.5))
    sources = [ctrl.step(x, x_ref).source for _ in range(5)]
    assert sources == [
        InputSource.SOLUTION,
        InputSource.PREVIOUS_PLAN,
        InputSource.PREVIOUS_PLAN,
        InputSource.HOVER,
        InputSource.HOVER,
    ]
    np.testing.assert_allclose(ctrl.step(x, x_ref).u, seed_dynamics.hover_input())


def test_cold_retry_after_a_failed_warm_solve(seed_dynamics):
    nlp = MultipleShooting(N=10, h=0.05).transcribe(seed_ocp(seed_dynamics))
    solver = FailingSolver(IpoptSolver(nlp), fail_calls={2})
    ctrl = NmpcController(nlp, solver)
    x, x_ref = hover_state((0, 0, 0.2)), hover_state((0, 0, 0.5))
    ctrl.step(x, x_ref)
    step = ctrl.step(x, x_ref)
    assert step.solves == 2 and step.source is InputSource.SOLUTION


def test_warm_start_saves_iterations(seed_dynamics):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    x_ref = hover_state((-0.5, 0.5, 0.5))
    iters = {}
    for warm in (False, True):
        ctrl = NmpcController(nlp, IpoptSolver(nlp), ControllerOptions(warm_start=warm))
        res = run_closed_loop(ctrl, Plant(seed_dynamics), hover_state((0, 0, 0)), x_ref, LoopOptions(max_time=0.5))
        iters[warm] = sum(res.iterations[1:])
    assert iters[True] < iters[False]


def test_ipopt_built_again_for_the_same_nlp_takes_its_derivatives_and_iterates_the_same(seed_dynamics):
    """IPOPT's derivative functions are derived once per NLP in a process (crazympc.solvers.ipopt):
    an NLP transcribed again (another object, the same expression graph) takes the kept ones; the
    cold and the warm solves of both are the same bit for bit; another NLP gets its own."""
    from crazympc.solvers import ipopt

    ipopt.clear_derivatives()
    nlps = [MultipleShooting(N=10, h=0.05).transcribe(seed_ocp(seed_dynamics)) for _ in range(2)]
    solvers = [IpoptSolver(nlp) for nlp in nlps]
    assert len(ipopt._DERIVATIVES) == 1
    kept = next(iter(ipopt._DERIVATIVES.values()))["hess_lag"]
    assert solvers[1]._cold.get_function("nlp_hess_l").n_instructions() == kept.n_instructions()
    x0, x_ref = hover_state((0.0, 0.0, 0.2)), hover_state((0.5, -0.5, 0.5))
    runs = []
    for nlp, solver in zip(nlps, solvers, strict=True):
        p = nlp.parameters(x0, x_ref)
        cold = solver.solve(p, nlp.initial_guess(x0))
        warm = solver.solve(
            p, nlp.w_layout.shift(cold.w), nlp.w_layout.shift(cold.lam_w), nlp.g_layout.shift(cold.lam_g)
        )
        assert cold.success and warm.success
        runs.append((cold, warm))
    for a, b in zip(runs[0], runs[1], strict=True):
        assert a.iterations == b.iterations
        np.testing.assert_array_equal(a.w, b.w)
        np.testing.assert_array_equal(a.lam_g, b.lam_g)
    IpoptSolver(MultipleShooting(N=5, h=0.05).transcribe(seed_ocp(seed_dynamics)))
    assert len(ipopt._DERIVATIVES) == 2


@pytest.mark.slow
def test_paper_dms_is_run_as_it_is_and_its_failures_reported():
    # docs/model.md, measured: with h = 0.01 s (a 0.2 s horizon) and the 0.5 rad/s rate bound the
    # exact NLP goes infeasible in closed loop and the vehicle leaves the box.
    run = simulate(load_config("dms", "setpoint", "paper"))
    lp = run.loop
    s = run.summary()
    assert s["failures"] > 0 and s["failures"] == sum(src != "solution" for src in lp.source)
    assert not s["inside_box"]
    for k, ok in enumerate(lp.success):
        if ok:
            np.testing.assert_array_equal(lp.u[k], lp.u_planned[k])
        else:
            assert lp.status[k] != "Solve_Succeeded"
    # but it came close before failing
    assert min(lp.deviation) < 0.1


def test_a_control_period_below_h_steps_the_controller_at_the_flight_rate():
    """50 Hz on h = 0.05 s, as the flight loop flies (the default preset's): a solve every 0.02 s, the
    plan's nodes still h apart, the estimator told the period."""
    over = ["task.max_time=2.0", "task.stop_at_tolerance=false"]
    every_h = simulate(load_config("dms", "setpoint", "default", overrides=[*over, "task.control_period=0.05"]))
    fast = simulate(load_config("dms", "setpoint", "default", overrides=over))  # the default's 50 Hz
    lp = fast.loop
    assert lp.h == 0.02 and every_h.loop.h == 0.05
    np.testing.assert_allclose(np.diff(lp.t), 0.02, atol=1e-12)
    assert lp.steps == 100 == len(lp.u) and lp.failures == 0
    assert np.asarray(lp.x_plan).shape[1] == fast.config.transcription.N + 1  # the plan still spans N h = 1 s
    assert lp.steps_to_converge is not None and every_h.loop.steps_to_converge is not None
    # Solving 2.5 times as often reaches the set-point no later (1.88 s against 1.95 s).
    assert lp.steps_to_converge * 0.02 <= every_h.loop.steps_to_converge * 0.05


@pytest.mark.parametrize(
    ("value", "fragment"),
    [("0.1", "task.control_period = 0.1 s must be positive and at most"), ("0", "task.control_period = 0")],
)
def test_a_control_period_above_h_or_not_positive_is_refused(value, fragment):
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        load_config("dms", "setpoint", "default", overrides=[f"task.control_period={value}"])


def test_on_the_motors_path_the_default_prediction_needs_the_plant_to_lag():
    """The `default` preset predicts a 0.1 s motor lag. On the motors path the NMPC closes the attitude
    loop itself: on instantaneous motors that prediction makes it diverge; on motors that do lag
    (0.07 s) it reaches the set-point."""
    over = ["plant.command_path='motors'", "task.control_period=0.05", "task.max_time=2.0"]
    fast = simulate(load_config("dms", "setpoint", "default", overrides=[*over, "plant.motor_tau=0"]))
    assert fast.loop.stopped.startswith("left the box")
    lagging = simulate(load_config("dms", "setpoint", "default", overrides=[*over, "plant.motor_tau=0.07"]))
    assert lagging.loop.steps_to_converge is not None and lagging.loop.failures == 0
