"""The augmented prediction model (motor lag, disturbance) and the offset-free, lag-aware, delay-compensated
controller: model facts, the estimator against the plant, and the offsets it removes."""

from __future__ import annotations

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.dynamics import STATE, Dynamics, euler_to_quat, hover_state, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.estimation import PredictionOptions, PredictiveController
from crazympc.params import load_params
from crazympc.runner import (
    build_controller,
    build_dynamics,
    build_ocp,
    build_plant,
    build_transcription,
    loop_options,
    simulate,
)
from crazympc.sim.closed_loop import run_closed_loop

G = 9.81


def test_augmented_state_sizes_and_names(seed_dynamics):
    p = load_params("seed_corrected")
    assert Dynamics(p, motor_tau=0.1).nx == 17
    assert Dynamics(p, disturbance=True).nx == 16
    both = Dynamics(p, motor_tau=0.1, disturbance=True)
    assert both.nx == 20 and both.state_names[-7:] == ("m1", "m2", "m3", "m4", "dx", "dy", "dz")
    assert both.rigid().nx == 13 and seed_dynamics.rigid() is seed_dynamics
    x = both.augment(hover_state((0, 0, 0.5)))
    assert np.allclose(x[both.motor_slice], both.hover_input()) and np.allclose(x[both.disturbance_slice], 0)
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ConfigError, match="motor_tau"):
            Dynamics(p, motor_tau=bad)


def test_motor_states_follow_the_command_with_the_time_constant(seed_dynamics):
    tau = 0.1
    dyn = Dynamics(seed_dynamics.params, motor_tau=tau)
    x = dyn.augment(hover_state((0, 0, 0.5)), motors=np.full(4, 10.0))
    u = np.full(4, 20.0)
    xdot = dyn.xdot(x, u)
    assert np.allclose(xdot[dyn.motor_slice], (u - 10.0) / tau)
    # The rotor forces come from the motor states, not the command: 10 krpm each is below hover, so it sinks.
    vz_dot = xdot[STATE.v][2]
    ct, m = seed_dynamics.params.thrust_coefficient, seed_dynamics.params.mass
    assert vz_dot == pytest.approx(4 * ct * 10.0**2 / m - seed_dynamics.params.gravity, rel=1e-9)


def test_disturbance_is_a_world_frame_acceleration(seed_dynamics):
    dyn = Dynamics(seed_dynamics.params, disturbance=True)
    x13 = hover_state((0, 0, 0.5))
    x13[STATE.q] = euler_to_quat(0.2, -0.1, 0.7)
    d = np.array([0.3, -0.2, -1.0])
    u = seed_dynamics.hover_input()
    extra = dyn.xdot(dyn.augment(x13, d=d), u)[STATE.v] - seed_dynamics.xdot(x13, u)[STATE.v]
    assert np.allclose(rotation_matrix(x13[STATE.q]) @ extra, d, atol=1e-12)
    assert np.allclose(dyn.xdot(dyn.augment(x13, d=d), u)[dyn.disturbance_slice], 0)


def _controller(overrides):
    cfg = load_config("dms", "hover", "fair", overrides=["solver.backend=ipopt", *overrides])
    nlp = build_transcription(cfg).transcribe(build_ocp(cfg, build_dynamics(cfg)))
    return cfg, build_controller(cfg, nlp)


def test_estimator_predicts_the_plant_exactly_when_the_model_is_exact():
    """Motor lag and a latency inside the period, modelled exactly: the estimator's one-period prediction
    is the plant's next state, and the disturbance estimate stays zero."""
    over = ["plant.motor_tau=0.1", "plant.latency=0.01", "prediction.motor_tau=0.1", "prediction.delay=0.01"]
    cfg, ctrl = _controller([*over, "prediction.offset_free=true"])
    assert isinstance(ctrl, PredictiveController)
    plant = build_plant(cfg)
    x = hover_state((0.1, -0.1, 0.4))
    x_ref = hover_state((0.0, 0.0, 0.5))
    run = plant.start(x, np.random.default_rng(0), ctrl.dynamics.hover_input())
    n = round(ctrl.h / cfg.plant.dt)
    lat = round(0.01 / cfg.plant.dt)
    for k in range(12):
        st = ctrl.step(x, x_ref)
        x = run.advance(n, [(lat, st.u)])
        if k >= 1:
            predicted = ctrl._predict_period(ctrl._last)  # what the controller expects to measure next
            assert np.allclose(predicted[: STATE.size], x, atol=2e-6), k
            assert np.allclose(predicted[ctrl.dynamics.motor_slice], run.motor_speeds, atol=1e-4), k
    assert np.max(np.abs(ctrl.disturbance)) < 1e-3


def test_disturbance_estimate_finds_a_thrust_error():
    """Plant rotors 20 % weaker: at hover the model's thrust is m g / 0.8, so d_z -> g - g / 0.8 = -g/4."""
    cfg = load_config(
        "dms", "hover", "fair", overrides=["plant.thrust_scale=0.8", "prediction.offset_free=true", "task.max_time=3.0"]
    )
    nlp = build_transcription(cfg).transcribe(build_ocp(cfg, build_dynamics(cfg)))
    ctrl = build_controller(cfg, nlp)
    x = hover_state((0, 0, 0.5))
    res = run_closed_loop(ctrl, build_plant(cfg), x, x, loop_options(cfg))
    assert res.steps == 60
    assert ctrl.disturbance[2] == pytest.approx(-G / 4, rel=0.02)
    assert abs(ctrl.disturbance[0]) < 1e-3 and abs(ctrl.disturbance[1]) < 1e-3
    assert res.deviation[-1] < 0.005


@pytest.mark.slow
def test_offset_free_lag_aware_nmpc_holds_a_weak_lagging_vehicle_without_offset():
    """The issue's case: thrust coefficient 20 % below the model's, 0.1 s motor lag. Without the options
    the hover sags and swings (0.04-0.12 m in the last second, measured); with them the steady error is
    below 1 cm and the rates settle."""
    plant = ["plant.motor_tau=0.1", "plant.thrust_scale=0.8", "task.max_time=4.0", "solver.backend=rti"]
    runs = {}
    for name, extra in (
        ("plain", []),
        ("offset-free, lag-aware", ["prediction.motor_tau=0.1", "prediction.offset_free=true"]),
    ):
        cfg = load_config("dms", "hover-perturbed", "fair", overrides=[*plant, *extra])
        runs[name] = simulate(cfg).loop
    plain, fixed = runs["plain"], runs["offset-free, lag-aware"]
    last = slice(-20, None)  # the last second
    assert max(plain.deviation[last]) > 0.05  # several cm off (it sags and swings)
    assert max(fixed.deviation[last]) < 0.01
    rates = np.abs(np.asarray(fixed.x)[last, 10:13])
    assert rates.max() < 0.05  # no sustained rate oscillation
    assert fixed.failures == 0


def test_prediction_options_are_validated():
    with pytest.raises(ConfigError, match="observer_gain"):
        PredictionOptions(observer_gain=0.0)
    with pytest.raises(ConfigError, match="delay"):
        PredictionOptions(delay=-0.01)
    with pytest.raises(ConfigError, match="below the control period"):
        _controller(["prediction.delay=0.05"])
    with pytest.raises(ConfigError, match="must be 13 finite"):
        _controller(["prediction.offset_free=true"])[1].step(np.full(13, np.nan), hover_state())


def test_the_disturbance_estimate_is_the_same_at_any_call_period():
    """Rotors 20 % weaker, the estimator stepped once per h (as in simulation) and at h / 2.5 (the
    flight's 50 Hz on h = 0.05 s, the time since the last step passed in): both estimates converge to
    the same d_z (within 2 % of -g/4), follow the same trajectory once past the first transient, and
    the hover holds without a rate oscillation."""
    cfg = load_config(
        "dms",
        "hover",
        "fair",
        overrides=["solver.backend=ipopt", "plant.thrust_scale=0.8", "prediction.offset_free=true"],
    )
    runs = {}
    for period in (0.05, 0.02):
        ctrl = build_controller(cfg, build_transcription(cfg).transcribe(build_ocp(cfg, build_dynamics(cfg))))
        x_ref = hover_state((0, 0, 0.5))
        x = x_ref.copy()
        run = build_plant(cfg).start(x, np.random.default_rng(0), ctrl.dynamics.hover_input())
        n = round(period / cfg.plant.dt)
        d_z, rates = {}, []
        for k in range(round(3.0 / period)):
            st = ctrl.step(x, x_ref, dt=None if period == ctrl.h else period)
            x = run.advance(n, [(0, st.u)])
            d_z[round((k + 1) * period, 6)] = ctrl.disturbance[2]
            rates.append(np.abs(x[STATE.w]).max())
        assert d_z[3.0] == pytest.approx(-G / 4, rel=0.02), period
        assert np.linalg.norm(x[STATE.p] - x_ref[STATE.p]) < 0.005, period
        assert max(rates[-round(1.0 / period) :]) < 0.01, period  # the last second: no oscillation
        runs[period] = d_z
    for t in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0):
        assert runs[0.02][t] == pytest.approx(runs[0.05][t], rel=0.01), t
    # a time since the last step that is not a positive time is refused
    ctrl = build_controller(cfg, build_transcription(cfg).transcribe(build_ocp(cfg, build_dynamics(cfg))))
    with pytest.raises(ConfigError, match="positive time"):
        ctrl.step(hover_state((0, 0, 0.5)), hover_state((0, 0, 0.5)), dt=0.0)
