"""Plant realism: every option is off by default, each one changes the plant measurably and as its
physics says, the closed loop sees a 13-state estimate while the true state is logged, and a seed
reproduces a run bit for bit."""

from __future__ import annotations

import math
from dataclasses import fields
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.config import PlantSection, load_config
from crazympc.controller import ControlStep, InputSource
from crazympc.dynamics import STATE, Dynamics, InputModel, euler_to_quat, hover_state, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.params import load_params
from crazympc.runner import build_controller, build_dynamics, build_ocp, build_plant, build_transcription, simulate
from crazympc.setpoint import ThrustMap, attitude_setpoint
from crazympc.sim.closed_loop import LoopOptions, run_closed_loop
from crazympc.sim.onboard import OnboardFirmware
from crazympc.sim.plant import Plant, PlantConfig
from crazympc.sim.realism import (
    CRAZYFLIE_LINEAR_DRAG,
    MOTOR_TAU_RANGE,
    VIRTUAL_CF_MOTOR_TAU,
    GustFilter,
    PlantRealism,
)

DRAG = "plant.drag=[0.015, 0.015, 0.013]"


def rng() -> np.random.Generator:
    return np.random.default_rng(0)


class StubController:
    """A controller with a fixed input schedule ``u_of(k)``; records the states it is handed."""

    def __init__(self, dynamics: Dynamics, h: float, u_of):
        self.nlp = SimpleNamespace(h=h, ocp=SimpleNamespace(dynamics=dynamics))
        self.u_of, self.seen = u_of, []

    def step(self, x, x_ref):
        self.seen.append(np.array(x))
        u = np.asarray(self.u_of(len(self.seen) - 1), dtype=float)
        sol = SimpleNamespace(x=np.tile(x, (2, 1)), u=u[None, :], status="stub", iterations=0, max_violation=0.0)
        return ControlStep(u, InputSource.SOLUTION, sol, 1, 0.0, 0.0)


def hover_perturbed(overrides=(), max_time=0.5):
    return simulate(load_config("dms", "hover-perturbed", "fair", overrides=[f"task.max_time={max_time}", *overrides]))


def _toml(value) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(repr(v) for v in value) + "]"
    if isinstance(value, str):  # a str enum
        return f'"{value}"'
    return repr(value)


@pytest.fixture(scope="module")
def nominal_run():
    return hover_perturbed()


# ---- off by default, and exactly nominal then ---------------------------------------------------


def test_every_option_is_off_by_default():
    r = PlantRealism()
    assert r.is_nominal and r.active() == []
    assert not (r.has_motor_lag or r.has_drag or r.has_gusts or r.has_estimate_error or r.mismatched)
    assert r.command_path == "motors"
    section = load_config("dms", "setpoint", "paper").plant
    assert section.realism() == r
    assert {f.name for f in fields(PlantRealism)} < {f.name for f in fields(PlantSection)}
    plant = Plant(Dynamics(load_params("seed_corrected")))
    assert not plant.extended and plant.nx == 13 and plant.latency_steps == 0


def test_defaults_give_exactly_todays_trajectory(nominal_run, seed_dynamics):
    # all realism keys written out at their default values ...
    overrides = [f"plant.{f.name}={_toml(getattr(PlantRealism(), f.name))}" for f in fields(PlantRealism)]
    assert len(overrides) == 14
    explicit = hover_perturbed(overrides)
    # ... and Algorithm 1 as it was written before the realism options existed
    cfg = load_config("dms", "hover-perturbed", "fair", overrides=["task.max_time=0.5"])
    ctrl = build_controller(cfg, build_transcription(cfg).transcribe(build_ocp(cfg, build_dynamics(cfg))))
    plant = Plant(build_dynamics(cfg))
    x = nominal_run.loop.x[0]
    x_ref = hover_state(cfg.task.target)
    old = [x]
    for _ in range(nominal_run.loop.steps):
        x = plant.simulate(x, ctrl.step(x, x_ref).u, cfg.transcription.h)
        old.append(x)
    for run in (nominal_run, explicit):
        np.testing.assert_array_equal(np.asarray(run.loop.x), np.asarray(old))
        np.testing.assert_array_equal(np.asarray(run.loop.x_estimate), np.asarray(run.loop.x[:-1]))
        assert run.loop.setpoints == []


def test_a_seed_alone_changes_nothing(nominal_run):
    np.testing.assert_array_equal(np.asarray(hover_perturbed(["plant.seed=5"]).loop.x), np.asarray(nominal_run.loop.x))


# ---- each option changes the plant measurably ------------------------------------------------------

CASES = {
    "motor_tau": (["plant.motor_tau=0.07"], []),
    "drag": ([DRAG], []),
    "latency": (["plant.latency=0.02"], []),
    "noise_std": (["plant.noise_std=[0.005, 0.01, 0.005, 0.02]"], []),
    "bias": (["plant.bias=[0.02, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]"], []),
    "wind": ([DRAG, "plant.wind=[2, 0, 0]"], [DRAG]),
    "gust_std": ([DRAG, "plant.gust_std=[1, 1, 0.5]"], [DRAG]),
    "gust_tau": ([DRAG, "plant.gust_std=[1, 1, 0.5]", "plant.gust_tau=0.2"], [DRAG, "plant.gust_std=[1, 1, 0.5]"]),
    "mass_scale": (["plant.mass_scale=1.1"], []),
    "inertia_scale": (["plant.inertia_scale=1.3"], []),
    "thrust_scale": (["plant.thrust_scale=0.9"], []),
    "arm_scale": (["plant.arm_scale=0.8"], []),
    "command_path": (["plant.motor_tau=0.07", 'plant.command_path="setpoints"'], ["plant.motor_tau=0.07"]),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_each_option_changes_the_closed_loop_measurably(name, nominal_run):
    on, base = CASES[name]
    run = hover_perturbed(on)
    ref = nominal_run if not base else hover_perturbed(base)
    assert name in run.config.plant.realism().active()
    assert set(run.config.plant.realism().active()) - set(ref.config.plant.realism().active()) == {name}
    x, x_ref = np.asarray(run.loop.x), np.asarray(ref.loop.x)
    assert x.shape == x_ref.shape and x.shape[1] == 13  # the loop sees the 13-state, whatever the plant
    assert np.max(np.abs(x[:, STATE.p] - x_ref[:, STATE.p])) > 1e-3  # more than a millimetre apart


# ---- motor lag ---------------------------------------------------------------------------------


@pytest.mark.parametrize("tau", MOTOR_TAU_RANGE)
def test_motor_speed_reaches_63_percent_at_tau(seed_dynamics, tau):
    plant = Plant(seed_dynamics, realism=PlantRealism(motor_tau=tau))
    assert plant.extended and plant.nx == 17
    u0 = seed_dynamics.hover_input()
    u1 = u0 + np.array([2.0, 1.0, -1.0, 0.5])
    run = plant.start(hover_state((0, 0, 0.5)), rng(), u0)
    np.testing.assert_array_equal(run.motor_speeds, u0)  # steady state for the initial command
    n_tau = round(tau / plant.config.dt)
    fractions = []
    x = run.advance(n_tau - 1, [(0, u1)])
    fractions.append((run.motor_speeds - u0) / (u1 - u0))
    run.advance(1)
    fractions.append((run.motor_speeds - u0) / (u1 - u0))
    run.advance(1)
    fractions.append((run.motor_speeds - u0) / (u1 - u0))
    target = 1.0 - math.exp(-1.0)
    assert np.all(fractions[0] < target) and np.all(fractions[2] > target)  # crossed within one plant step
    np.testing.assert_allclose(fractions[1], target, atol=1e-9)
    assert x.shape == (13,) and run.x.shape == (13,)


def test_motor_lag_delays_the_thrust(seed_dynamics):
    # with lag the vertical speed after a thrust step is the integral of the lagged force
    dyn, tau, t = seed_dynamics, 0.1, 0.05
    u0 = dyn.hover_input()
    lagged = Plant(dyn, realism=PlantRealism(motor_tau=tau)).start(hover_state((0, 0, 0.5)), rng(), u0)
    instant = Plant(dyn).start(hover_state((0, 0, 0.5)), rng(), u0)
    u1 = 1.1 * u0
    vz_lag = lagged.advance(50, [(0, u1)])[9]
    vz_now = instant.advance(50, [(0, u1)])[9]
    a_full = 4 * dyn.params.thrust_coefficient * u1[0] ** 2 / dyn.params.mass - dyn.params.gravity
    assert vz_now == pytest.approx(a_full * t, rel=1e-9)
    assert 0 < vz_lag < 0.5 * vz_now


def test_the_extended_plant_integrates_alike_with_rk4_and_cvodes(seed_dynamics):
    realism = PlantRealism(motor_tau=0.07, drag=CRAZYFLIE_LINEAR_DRAG, wind=(1.0, 0.0, 0.0), gust_std=(0.3, 0.3, 0.1))
    u0 = seed_dynamics.hover_input()
    assert PlantConfig(integrator="rk4").integrator == "rk4"  # a plain string is not taken for CVODES
    finals = []
    for integrator in ("rk4", "cvodes"):
        run = Plant(seed_dynamics, PlantConfig(integrator=integrator), realism).start(hover_state(), rng(), u0)
        run.advance(50, [(0, 1.02 * u0)])
        finals.append(np.r_[run.advance(250), run.motor_speeds])
    assert 0 < np.max(np.abs(finals[0] - finals[1])) < 1e-7


# ---- drag and wind -----------------------------------------------------------------------------


def test_drag_decelerates_at_drag_v_over_m_in_the_body_frame(seed_dynamics):
    drag = (0.015, 0.03, 0.013)
    plant = Plant(seed_dynamics, realism=PlantRealism(drag=drag))
    m = seed_dynamics.params.mass
    x0 = hover_state((0, 0, 0.5))
    x0[STATE.q] = euler_to_quat(0.0, 0.0, math.pi / 2)  # nose along world +y: body x is world y
    x0[STATE.v] = (1.0, 0.0, 0.0)
    run = plant.start(x0, rng(), seed_dynamics.hover_input())
    x1 = run.advance(1)
    decel = (x0[7] - x1[7]) / plant.config.dt
    assert decel == pytest.approx(drag[0] * 1.0 / m, rel=1e-3)  # body x coefficient, not world y's
    x = run.advance(499)
    np.testing.assert_allclose(x[7], math.exp(-drag[0] / m * 0.5), rtol=1e-9)  # v(t) = v0 exp(-D t / m)
    np.testing.assert_allclose((rotation_matrix(x[STATE.q]) @ x[STATE.v])[:2], [0.0, x[7]], atol=1e-12)


def test_constant_wind_with_drag_pushes_a_hovering_vehicle_downwind(seed_dynamics):
    wind = np.array([1.0, -2.0, 0.0])
    plant = Plant(seed_dynamics, realism=PlantRealism(drag=CRAZYFLIE_LINEAR_DRAG, wind=tuple(wind)))
    m, D = seed_dynamics.params.mass, np.asarray(CRAZYFLIE_LINEAR_DRAG)
    run = plant.start(hover_state((0, 0, 0.5)), rng(), seed_dynamics.hover_input())
    x = run.advance(1000)
    np.testing.assert_allclose(x[STATE.v], wind * (1 - np.exp(-D / m * 1.0)), rtol=1e-9, atol=1e-12)
    assert x[0] > 0 and x[1] < 0 and x[0] == pytest.approx(-0.5 * x[1], rel=1e-9)


@pytest.mark.slow
def test_closed_loop_hover_in_wind_settles_downwind():
    calm = simulate(load_config("dms", "hover", "fair", overrides=[DRAG]))
    windy = simulate(load_config("dms", "hover", "fair", overrides=[DRAG, "plant.wind=[2, 0, 0]"]))
    assert abs(calm.loop.x[-1][0]) < 1e-6
    assert windy.loop.x[-1][0] > 0.005  # the NMPC has no integral action: a steady downwind offset
    assert windy.loop.failures == 0


def test_gusts_have_the_configured_std_and_correlation():
    std, tau, dt = (0.5, 1.0, 0.2), 0.05, 0.01
    g = GustFilter(std, tau, dt, np.random.default_rng(3)).sample(200_000)
    np.testing.assert_allclose(g.std(axis=0), std, rtol=0.03)
    np.testing.assert_allclose(g.mean(axis=0), 0.0, atol=0.05 * max(std))
    for lag in (1, 5):
        corr = [np.corrcoef(g[:-lag, i], g[lag:, i])[0, 1] for i in range(3)]
        np.testing.assert_allclose(corr, math.exp(-lag * dt / tau), atol=0.01)
    again = GustFilter(std, tau, dt, np.random.default_rng(3))
    np.testing.assert_array_equal(np.vstack([again.sample(1000), again.sample(199_000)]), g)  # chunking is free


# ---- latency -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("latency", "arrival"), [(0.0, 0.01), (0.015, 0.025), (0.02, 0.03)])
def test_latency_delays_the_first_response_by_exactly_that(seed_dynamics, latency, arrival):
    dyn, h = seed_dynamics, 0.01
    u_hover = dyn.hover_input()
    u_up = 1.05 * u_hover
    ctrl = StubController(dyn, h, lambda k: u_hover if k == 0 else u_up)  # the step is decided at t = h
    plant = Plant(dyn, realism=PlantRealism(latency=latency))
    res = run_closed_loop(ctrl, plant, hover_state((0, 0, 0.5)), hover_state((0, 0, 0.5)), LoopOptions(max_time=0.05))
    a = 4 * dyn.params.thrust_coefficient * u_up[0] ** 2 / dyn.params.mass - dyn.params.gravity
    for t, x in zip(res.t, res.x, strict=True):
        expected = a * max(t - arrival, 0.0)
        assert x[9] == pytest.approx(expected, rel=1e-9, abs=1e-12), t


def test_latency_must_be_a_whole_number_of_plant_steps(seed_dynamics):
    with pytest.raises(ConfigError, match=r"plant.latency = 0.0005 s must be a whole number of plant steps"):
        Plant(seed_dynamics, PlantConfig(dt=0.001), PlantRealism(latency=0.0005))
    assert Plant(seed_dynamics, PlantConfig(dt=0.001), PlantRealism(latency=0.037)).latency_steps == 37


# ---- estimate noise and bias -------------------------------------------------------------------


def test_estimate_has_the_configured_noise_and_bias_and_the_true_state_is_logged(seed_dynamics):
    std = (0.01, 0.02, 0.03, 0.05)
    bias = (0.1, -0.2, 0.05, 0.01, 0.0, -0.03, 0.02, -0.01, 0.0, 0.1, 0.0, -0.2)
    x0 = hover_state((0, 0, 0.5))
    x0[STATE.q] = euler_to_quat(0.1, -0.2, 0.7)  # not level: the attitude error is a body rotation
    u = seed_dynamics.hover_input()

    def run(realism):
        ctrl = StubController(seed_dynamics, 0.001, lambda k: u)
        plant = Plant(seed_dynamics, realism=realism)
        return ctrl, run_closed_loop(ctrl, plant, x0, x0, LoopOptions(max_time=3.0, stop_at_tolerance=False))

    ctrl, res = run(PlantRealism(noise_std=std, bias=bias, seed=11))
    _, clean = run(PlantRealism())
    np.testing.assert_array_equal(np.asarray(res.x), np.asarray(clean.x))  # the stub ignores what it sees
    est, true = np.asarray(res.x_estimate), np.asarray(res.x[:-1])
    np.testing.assert_array_equal(est, np.asarray(ctrl.seen))
    n = len(est)
    assert n == 3000
    err = {
        "p": est[:, STATE.p] - true[:, STATE.p],
        "v": est[:, STATE.v] - true[:, STATE.v],
        "a": (
            Rotation.from_quat(true[:, STATE.q], scalar_first=True).inv()
            * Rotation.from_quat(est[:, STATE.q], scalar_first=True)
        ).as_rotvec(),
        "w": est[:, STATE.w] - true[:, STATE.w],
    }
    for i, key in enumerate("pvaw"):
        e, s, b = err[key], std[i], np.asarray(bias[3 * i : 3 * i + 3])
        np.testing.assert_allclose(e.mean(axis=0), b, atol=5 * s / math.sqrt(n))
        np.testing.assert_allclose(e.std(axis=0), s, rtol=0.06)
    assert np.all(np.einsum("ij,ij->i", est[:, STATE.q], true[:, STATE.q]) > 0)  # same hemisphere
    np.testing.assert_allclose(np.linalg.norm(est[:, STATE.q], axis=1), 1.0, atol=1e-12)
    x_all = np.asarray(res.x)
    # the deviation is the true one (the estimate is 0.1 m off in x, the true state moves by metres)
    np.testing.assert_allclose(res.deviation, np.linalg.norm(x_all[:, STATE.p] - x0[STATE.p], axis=1), rtol=1e-14)


# ---- parameter mismatch ------------------------------------------------------------------------


@pytest.mark.parametrize("input_model", list(InputModel))
@pytest.mark.parametrize(("option", "scale", "factor"), [("mass_scale", 1.1, 1 / 1.1), ("thrust_scale", 0.9, 0.9)])
def test_mismatched_plant_moves_under_the_controllers_hover_input(input_model, option, scale, factor):
    ctrl_dyn = Dynamics(load_params("seed_corrected"), input_model)
    plant = Plant(ctrl_dyn, realism=PlantRealism(**{option: scale}))
    field = {"mass_scale": "mass", "thrust_scale": "thrust_coefficient"}[option]
    assert getattr(plant.dynamics.params, field) == pytest.approx(scale * getattr(ctrl_dyn.params, field))
    g, t = ctrl_dyn.params.gravity, 0.5
    run = plant.start(hover_state((0, 0, 0.5)), rng(), ctrl_dyn.hover_input())
    x = run.advance(500)
    a = g * factor - g  # T = m_controller g; a = T / m_plant - g, or Ct_plant / Ct_controller * g - g
    assert x[2] - 0.5 == pytest.approx(0.5 * a * t**2, rel=1e-9)
    assert x[9] == pytest.approx(a * t, rel=1e-9)


@pytest.mark.parametrize(("option", "scale", "ratio"), [("arm_scale", 1.2, 1.2), ("inertia_scale", 1.25, 0.8)])
def test_arm_and_inertia_scale_the_angular_acceleration(seed_dynamics, option, scale, ratio):
    u = seed_dynamics.hover_input() + np.array([-0.5, -0.5, 0.5, 0.5])  # a pure roll torque
    x0 = hover_state((0, 0, 0.5))
    nominal = Plant(seed_dynamics).simulate_steps(x0, u, 1)
    scaled = Plant(seed_dynamics, realism=PlantRealism(**{option: scale})).simulate_steps(x0, u, 1)
    assert nominal[10] > 0
    assert scaled[10] / nominal[10] == pytest.approx(ratio, rel=1e-9)


def test_build_plant_scales_the_controllers_parameter_set():
    cfg = load_config("dms", "hover", "fair", overrides=["plant.mass_scale=1.1", "plant.arm_scale=0.9"])
    plant, ctrl = build_plant(cfg).dynamics.params, build_dynamics(cfg).params
    assert plant.mass == pytest.approx(1.1 * ctrl.mass) and plant.arm_length == pytest.approx(0.9 * ctrl.arm_length)
    assert (plant.inertia_xx, plant.thrust_coefficient) == (ctrl.inertia_xx, ctrl.thrust_coefficient)


# ---- the onboard PID path ----------------------------------------------------------------------


def _fly_setpoint(roll_deg=0.0, pitch_deg=0.0, duration=1.0, **realism):
    dyn = Dynamics(load_params("seed_corrected"))
    plant = Plant(dyn, realism=PlantRealism(command_path="setpoints", motor_tau=VIRTUAL_CF_MOTOR_TAU, **realism))
    weight = dyn.params.mass * dyn.params.gravity
    sp = attitude_setpoint(math.radians(roll_deg), math.radians(pitch_deg), 0.0, weight, ThrustMap())
    onboard = OnboardFirmware(plant.nominal_dynamics, plant.config.dt)
    run = plant.start(hover_state((0, 0, 0.5)), rng(), sp, onboard)
    xs = [run.x]
    for _ in range(round(duration / 0.02)):  # re-sent at 50 Hz, as a ground station does
        xs.append(run.advance(20, [(0, sp)]))
    return np.asarray(xs)


def test_the_setpoints_path_needs_its_onboard_controller_and_the_motors_path_refuses_one(seed_dynamics):
    x0, u0 = hover_state((0, 0, 0.5)), seed_dynamics.hover_input()
    setpoints = Plant(seed_dynamics, realism=PlantRealism(command_path="setpoints", motor_tau=VIRTUAL_CF_MOTOR_TAU))
    with pytest.raises(ConfigError, match=r"command_path = 'setpoints' needs an onboard controller"):
        setpoints.start(x0, rng(), u0)
    motors = Plant(seed_dynamics)
    with pytest.raises(ConfigError, match=r"command_path = 'motors' drives the motors directly"):
        motors.start(x0, rng(), u0, OnboardFirmware(seed_dynamics, motors.config.dt))


def test_the_pid_path_uses_the_virtual_crazyflies_motor_lag():
    from crazympc.virtual_cf.vehicle import VehicleConfig

    assert VehicleConfig().motor_time_constant == VIRTUAL_CF_MOTOR_TAU
    assert MOTOR_TAU_RANGE[0] <= VIRTUAL_CF_MOTOR_TAU <= MOTOR_TAU_RANGE[1]


def test_level_hover_setpoint_holds_altitude_through_the_pids():
    xs = _fly_setpoint(duration=2.0)
    assert np.max(np.abs(xs[:, 2] - 0.5)) < 2e-3
    assert np.max(np.abs(xs[:, :2])) < 1e-6
    assert np.max(np.abs(xs[:, STATE.w])) < 1e-6


@pytest.mark.parametrize(
    ("roll", "pitch", "axis", "sign"), [(5, 0, 1, -1), (-5, 0, 1, 1), (0, 5, 0, 1), (0, -5, 0, -1)]
)
def test_setpoint_signs_through_the_firmware(roll, pitch, axis, sign):
    # setpoint.py: positive roll drops the right side (accelerates toward -y); positive pitch is nose
    # down (toward +x); cflib negates pitch on the wire, the firmware flips it back.
    xs = _fly_setpoint(roll, pitch, duration=0.6)
    v_world = rotation_matrix(xs[-1][STATE.q]) @ xs[-1][STATE.v]
    other = 1 - axis
    assert sign * v_world[axis] > 0.1  # about g tan(5 deg) = 0.86 m/s^2 for most of 0.6 s
    assert abs(v_world[other]) < 1e-6


def test_thrust_mismatch_acts_on_the_setpoint_path_too():
    assert _fly_setpoint(duration=0.5, thrust_scale=1.1)[-1][2] > 0.5 + 0.05


@pytest.mark.slow
def test_nmpc_through_the_firmware_reaches_the_setpoint():
    run = simulate(
        load_config(
            "dms",
            "setpoint",
            "fair",
            overrides=['plant.command_path="setpoints"', f"plant.motor_tau={VIRTUAL_CF_MOTOR_TAU}"],
        )
    )
    lp = run.loop
    assert lp.failures == 0 and lp.steps_to_converge is not None and lp.steps_to_converge <= 40
    assert len(lp.setpoints) == lp.steps and all(sp.thrust >= 1000 for sp in lp.setpoints)
    # toward -x (nose up: pitch < 0) and +y (left side down: roll < 0) at first
    early = lp.setpoints[:10]
    assert np.mean([sp.pitch_deg for sp in early]) < 0 and np.mean([sp.roll_deg for sp in early]) < 0
    np.testing.assert_allclose(lp.x[-1][:3], [-0.5, 0.5, 0.5], atol=0.05)


# ---- seeding -----------------------------------------------------------------------------------


def test_a_seed_reproduces_a_trial_bit_for_bit_and_another_seed_differs():
    noisy = [
        DRAG,
        "plant.gust_std=[0.5, 0.5, 0.2]",
        "plant.noise_std=[0.005, 0.01, 0.005, 0.02]",
        "plant.latency=0.013",
    ]
    a, b = hover_perturbed([*noisy, "plant.seed=7"]), hover_perturbed([*noisy, "plant.seed=7"])
    c = hover_perturbed([*noisy, "plant.seed=8"])
    for name in ("x", "x_estimate", "u"):
        np.testing.assert_array_equal(np.asarray(getattr(a.loop, name)), np.asarray(getattr(b.loop, name)))
        assert not np.array_equal(np.asarray(getattr(a.loop, name)), np.asarray(getattr(c.loop, name)))


# ---- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["plant.motor_tau=-0.1"], r"plant.motor_tau must be a finite number >= 0 s, got -0.1"),
        (["plant.motor_tau=nan"], r"plant.motor_tau must be a finite number, got nan"),
        (["plant.latency=0.0015"], r"plant.latency = 0.0015 s must be a whole number of plant steps"),
        (["plant.latency=-0.01"], r"plant.latency must be a finite number >= 0 s"),
        (["plant.drag=[0.01, 0.01]"], r"plant.drag must have 3 entries"),
        (["plant.drag=[nan, 0, 0]"], r"plant.drag\[0\] must be a finite number"),
        (["plant.drag=[-0.01, 0, 0]"], r"plant.drag\[0\] must be a finite number >= 0"),
        (["plant.noise_std=[0.1, 0.1, 0.1]"], r"plant.noise_std must have 4 entries"),
        (["plant.noise_std=[0.1, -0.1, 0.1, 0]"], r"plant.noise_std\[1\] must be a finite number >= 0"),
        (["plant.bias=[0, 0, 0]"], r"plant.bias must have 12 entries"),
        (["plant.wind=[1, 0, 0]"], r"plant.wind = \[1.0, 0.0, 0.0\] m/s has no effect without plant.drag"),
        (["plant.gust_std=[1, 0, 0]"], r"plant.gust_std = .* has no effect without plant.drag"),
        ([DRAG, "plant.gust_tau=0"], r"plant.gust_tau must be a finite number > 0 s"),
        (["plant.mass_scale=0"], r"plant.mass_scale must be a finite number > 0"),
        (["plant.inertia_scale=-1"], r"plant.inertia_scale must be a finite number > 0"),
        (["plant.mass_scale=3"], r"plant.mass_scale = 3.0: the scaled plant is not physical: .*cannot hover"),
        (["plant.command_path=firmware"], r"plant.command_path must be one of \['motors', 'setpoints'\]"),
        (['plant.command_path="setpoints"'], r"plant.command_path = 'setpoints' needs plant.motor_tau > 0"),
        (
            ['plant.command_path="setpoints"', "plant.motor_tau=0.07", "plant.dt=0.00125"],
            r"the firmware's PID period 0.002 s must be an integer multiple of plant.dt = 0.00125 s",
        ),
        (["plant.seed=-1"], r"plant.seed must be a non-negative integer"),
        (["plant.seed=1.5"], r"plant.seed must be an integer"),
        (["plant.wind=3"], r"plant.wind must be a list of numbers"),
    ],
)
def test_bad_realism_values_name_the_key(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config("dms", "setpoint", "fair", overrides=overrides)


def test_bad_realism_values_from_python_are_config_errors_too(seed_dynamics):
    with pytest.raises(ConfigError, match=r"plant.drag must have 3 entries"):
        PlantRealism(drag=(0.1, 0.1))
    with pytest.raises(ConfigError, match=r"plant.thrust_scale must be a finite number > 0"):
        PlantRealism(thrust_scale=float("nan"))
    with pytest.raises(ConfigError, match=r"Plant\.start"):
        Plant(seed_dynamics, realism=PlantRealism(motor_tau=0.1)).simulate(
            hover_state(), seed_dynamics.hover_input(), 0.01
        )


def test_cli_bad_realism_value_is_one_line_exit_2(tmp_path):
    result = CliRunner().invoke(app, ["simulate", "--set", "plant.latency=0.0015", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "plant.latency" in lines[0]
    assert not (tmp_path / "o").exists()
