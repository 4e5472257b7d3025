"""Integrators: measured order of accuracy, and the plant's accuracy and quaternion norm."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from crazympc.dynamics import STATE, euler_to_quat, hover_state
from crazympc.errors import ConfigError
from crazympc.integrators import CollocationScheme, rk4
from crazympc.sim.plant import Plant, PlantConfig, steps_per_period

T = 0.4


@pytest.fixture(scope="module")
def problem(seed_dynamics):
    """A tumbling, translating vehicle with uneven motors, and a tight reference solution."""
    dyn = seed_dynamics
    x0 = hover_state((0, 0, 0.5))
    x0[STATE.q] = euler_to_quat(0.2, -0.1, 0.3)
    x0[STATE.v] = (0.5, -0.3, 0.2)
    x0[STATE.w] = (2.0, -1.5, 3.0)
    u = dyn.hover_input() * np.array([1.1, 0.95, 1.05, 0.9])
    ref = solve_ivp(lambda t, x: dyn.xdot(x, u), (0, T), x0, method="DOP853", rtol=1e-13, atol=1e-14).y[:, -1]
    return dyn, x0, u, ref


def _error(step, n, x0, u, ref):
    x = x0.copy()
    for _ in range(n):
        x = np.asarray(step(x, u)).ravel()
    return np.linalg.norm(x - ref)


def _slope(make, steps, problem):
    """Order measured from the log-log slope of the error over the last two step halvings."""
    _, x0, u, ref = problem
    errors = [_error(make(T / n), n, x0, u, ref) for n in steps]
    return np.log(errors[-2] / errors[-1]) / np.log(steps[-1] / steps[-2])


def test_rk4_is_fourth_order(problem):
    dyn = problem[0]
    assert _slope(lambda h: rk4(dyn.f, h), [8, 16, 32], problem) == pytest.approx(4.0, abs=0.3)


def test_rk4_substeps_are_rk4_on_a_finer_grid(problem):
    dyn, x0, u, _ = problem
    one = np.asarray(rk4(dyn.f, 0.05, substeps=5)(x0, u)).ravel()
    five = x0.copy()
    for _ in range(5):
        five = np.asarray(rk4(dyn.f, 0.01)(five, u)).ravel()
    np.testing.assert_allclose(one, five, atol=1e-14)


STEPS = {1: [16, 32, 64], 2: [16, 32, 64], 3: [4, 8, 16], 4: [4, 8, 16], 5: [2, 4, 8]}


@pytest.mark.parametrize("family", ["legendre", "radau"])
@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5])
def test_collocation_order(problem, family, degree):
    # Gauss-Legendre degree d -> order 2d; Radau IIA degree d -> order 2d - 1.
    dyn = problem[0]
    scheme = CollocationScheme.create(family, degree)
    assert scheme.order == (2 * degree if family == "legendre" else 2 * degree - 1)
    slope = _slope(lambda h: scheme.integrator(dyn.f, h), STEPS[degree], problem)
    assert slope == pytest.approx(scheme.order, abs=0.5)


@pytest.mark.parametrize(("family", "degree"), [("chebyshev", 2), ("legendre", 0), ("legendre", 6), ("radau", 2.5)])
def test_bad_collocation_settings(family, degree):
    with pytest.raises(ConfigError, match="collocation"):
        CollocationScheme.create(family, degree)


def test_rk4_rejects_bad_substeps(seed_dynamics):
    with pytest.raises(ConfigError, match="substeps"):
        rk4(seed_dynamics.f, 0.01, substeps=0)


def test_plant_is_more_accurate_than_the_predictor(problem):
    dyn, x0, u, _ = problem
    h = 0.05
    ref = solve_ivp(lambda t, x: dyn.xdot(x, u), (0, h), x0, method="DOP853", rtol=1e-13, atol=1e-14).y[:, -1]
    ref[STATE.q] /= np.linalg.norm(ref[STATE.q])
    plant_err = np.linalg.norm(Plant(dyn).simulate(x0, u, h) - ref)
    cvodes_err = np.linalg.norm(Plant(dyn, PlantConfig(integrator="cvodes")).simulate(x0, u, h) - ref)
    predictor_err = np.linalg.norm(np.asarray(rk4(dyn.f, h)(x0, u)).ravel() - ref)
    assert plant_err < 1e-3 * predictor_err
    assert cvodes_err < 1e-6


def test_plant_keeps_the_quaternion_unit(problem):
    dyn, x0, u, _ = problem
    x = x0
    plant = Plant(dyn, PlantConfig(dt=0.01))
    for _ in range(100):
        x = plant.simulate(x, u, 0.05)
        assert abs(np.linalg.norm(x[STATE.q]) - 1.0) < 1e-14


def test_rk4_prediction_drifts_the_norm(problem):
    # Erratum 10: |q| = 1 is not enforced by the model; RK4 keeps it only to integration accuracy
    # (here, at 2-3 rad/s, a few 1e-5 after 1 s), which is why the plant renormalises.
    dyn, x0, u, _ = problem
    x = x0
    F = rk4(dyn.f, 0.01)
    for _ in range(100):
        x = np.asarray(F(x, u)).ravel()
    drift = abs(np.linalg.norm(x[STATE.q]) - 1.0)
    assert 1e-7 < drift < 1e-3


def test_controller_step_must_be_a_multiple_of_the_plant_step():
    assert steps_per_period(0.05, 0.001) == 50
    with pytest.raises(ConfigError, match="integer multiple"):
        steps_per_period(0.05, 0.003)
    with pytest.raises(ConfigError, match="positive"):
        steps_per_period(0.05, 0.0)
