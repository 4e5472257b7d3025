"""The baselines: the firmware's PID position controller and the linear MPC around hover.

Closed-loop facts on the nominal plant (``runner.build_plant``: the controller's parameter set,
RK4 at 1 ms, no rotor lag), the linear model against the dynamics, bounds, fallback, signs, errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from crazympc import runner
from crazympc.baselines import (
    PidBaseline,
    PidOptions,
    PositionPid,
    QpOptions,
    build_linear_mpc,
    linearise_at_hover,
)
from crazympc.baselines.run import simulate_baseline
from crazympc.config import load_config
from crazympc.controller import InputSource
from crazympc.dynamics import STATE, Dynamics, InputModel, hover_state, quat_to_euler
from crazympc.errors import ConfigError
from crazympc.firmware.commander import AxisMode, FirmwareSetpoint
from crazympc.firmware.firmware import Firmware
from crazympc.params import load_params
from crazympc.setpoint import ThrustMap
from crazympc.sim.closed_loop import LoopOptions, run_closed_loop
from crazympc.sim.plant import Plant, PlantConfig

SETPOINT = np.array([-0.5, 0.5, 0.5])  # the project's set-point task: (0, 0, 0) -> (-0.5, 0.5, 0.5)
HOVER = np.array([0.0, 0.0, 0.5])


def _cfg(task: str):
    return load_config("dms", task, "fair")


@pytest.fixture(scope="module")
def runs() -> dict:
    """Each baseline once on each task (shared by the closed-loop tests)."""
    out = {}
    for task in ("setpoint", "hover", "hover-perturbed"):
        for baseline in ("pid", "lmpc"):
            out[baseline, task] = simulate_baseline(_cfg(task), baseline)
    return out


# ---- the linear model -------------------------------------------------------------------------


@pytest.mark.parametrize("input_model", list(InputModel))
def test_linear_model_is_the_jacobian_of_the_dynamics_at_hover(input_model: InputModel) -> None:
    dyn = Dynamics(load_params("seed_corrected"), input_model)
    lin = linearise_at_hover(dyn)
    x_h, u_h = hover_state(), dyn.hover_input()
    np.testing.assert_allclose(dyn.xdot(x_h, u_h), 0.0, atol=1e-12)
    eps = 1e-6
    A_fd = np.column_stack(
        [(dyn.xdot(x_h + eps * e, u_h) - dyn.xdot(x_h - eps * e, u_h)) / (2 * eps) for e in np.eye(dyn.nx)]
    )
    B_fd = np.column_stack(
        [(dyn.xdot(x_h, u_h + eps * e) - dyn.xdot(x_h, u_h - eps * e)) / (2 * eps) for e in np.eye(dyn.nu)]
    )
    np.testing.assert_allclose(lin.A, A_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.B, B_fd, rtol=1e-6, atol=1e-9)
    # the facts the model rests on: pitching nose down (q_y > 0) accelerates toward +x at 2 g per
    # unit q_y, and qw is a constant mode (its row and column vanish at hover)
    g = dyn.params.gravity
    assert lin.A[7, 5] == pytest.approx(2 * g)
    assert not lin.A[3].any() and not lin.A[:, 3].any() and not lin.B[3].any()


def test_zero_order_hold_matches_a_fine_simulation_of_the_linear_model(seed_dynamics: Dynamics) -> None:
    lin = linearise_at_hover(seed_dynamics)
    h = 0.05
    Ad, Bd = lin.discretise(h)
    rng = np.random.default_rng(3)
    dx, du = 1e-2 * rng.standard_normal(13), 0.5 * rng.standard_normal(4)
    n = 2000  # RK4 of the linear ODE, error ~ (h/n)^4
    z = dx.copy()
    dt = h / n

    def f(v: np.ndarray) -> np.ndarray:
        return lin.A @ v + lin.B @ du

    for _ in range(n):
        k1 = f(z)
        k2 = f(z + dt / 2 * k1)
        k3 = f(z + dt / 2 * k2)
        k4 = f(z + dt * k3)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(Ad @ dx + Bd @ du, z, rtol=1e-9, atol=1e-12)


def test_linear_mpc_agrees_with_the_nmpc_to_first_order_near_hover() -> None:
    # Same OCP, same grid: the LMPC's first input differs from the NMPC's by O(perturbation^2).
    cfg = _cfg("hover")
    dyn = runner.build_dynamics(cfg)
    ocp = runner.build_ocp(cfg, dyn)
    nmpc = runner.build_controller(cfg, runner.build_transcription(cfg).transcribe(ocp))
    lmpc = build_linear_mpc(ocp, cfg.transcription.N, cfg.transcription.h)
    u_h, x_ref = dyn.hover_input(), hover_state(HOVER)
    ratios = []
    for d in (1e-3, 1e-4):
        x = hover_state(HOVER + np.array([d, -d, -d]))
        un, ul = nmpc.step(x, x_ref).u, lmpc.step(x, x_ref).u
        nmpc.reset()
        lmpc.reset()
        ratios.append(np.abs(ul - un).max() / np.abs(un - u_h).max())
    assert ratios[0] < 1e-2
    assert ratios[1] < 0.2 * ratios[0]  # the relative difference shrinks with the perturbation


def test_osqp_agrees_with_qpoases_on_the_first_input() -> None:
    cfg = _cfg("hover-perturbed")
    ocp = runner.build_ocp(cfg, runner.build_dynamics(cfg))
    x0, x_ref = runner.task_states(cfg)
    u = {}
    for plugin in ("osqp", "qpoases"):
        step = build_linear_mpc(ocp, 20, 0.05, QpOptions(plugin=plugin)).step(x0, x_ref)
        assert step.success
        u[plugin] = step.u
    np.testing.assert_allclose(u["osqp"], u["qpoases"], atol=1e-3)  # krpm (measured: 3e-7)


# ---- closed loop on the nominal plant -----------------------------------------------------------


@pytest.mark.parametrize("baseline", ["pid", "lmpc"])
def test_baselines_fly_the_setpoint_task(runs: dict, baseline: str) -> None:
    run = runs[baseline, "setpoint"]
    lp = run.loop
    assert lp.stopped == "reached" and lp.failures == 0
    np.testing.assert_allclose(lp.x[0][STATE.p], 0.0)
    np.testing.assert_allclose(lp.x_ref[STATE.p], SETPOINT)
    assert lp.final_deviation <= 0.05
    # measured: the PID gets within 0.05 m after 1.37 s (684 steps of 2 ms), the LMPC after
    # 1.1 s (22 steps of 50 ms), as the NMPC with the same grid (about 23 steps)
    limit = {"pid": 2.0, "lmpc": 1.5}[baseline]
    assert lp.steps_to_converge * lp.h <= limit
    s = run.summary()
    assert s["method"] == baseline and s["steps_to_converge"] == lp.steps_to_converge
    assert s["backend"] == {"pid": "firmware-pid", "lmpc": "qpsol-osqp"}[baseline]
    assert all(t > 0 and math.isfinite(t) for t in lp.t_solver)  # solve time recorded per step


def test_lmpc_holds_hover_exactly(runs: dict) -> None:
    lp = runs["lmpc", "hover"].loop
    assert lp.steps == 40 and lp.failures == 0
    assert max(lp.deviation) < 1e-6  # m: hover is the linearisation point


def test_pid_with_the_firmware_thrust_base_sags_then_recovers(runs: dict) -> None:
    # PID_VEL_THRUST_BASE = 36000 is 81 % of the 44,184 the 33 g seed vehicle needs (fw >= 2025.09
    # thrust map): the vehicle sinks until the velocity and position integrators make up for it.
    lp = runs["pid", "hover"].loop
    d = np.asarray(lp.deviation)
    assert lp.h == pytest.approx(0.002) and lp.steps == 1000
    assert 0.05 < d.max() < 0.12
    assert np.asarray(lp.x)[:, 2].min() > HOVER[2] - 0.12  # it sinks, it does not fall
    assert d[-1] < 0.05


def test_pid_with_a_calibrated_thrust_base_holds_hover() -> None:
    cfg = _cfg("hover")
    dyn = runner.build_dynamics(cfg)
    base = ThrustMap().raw_command(dyn.params.mass * dyn.params.gravity)
    lp = simulate_baseline(cfg, "pid", pid=PidOptions(thrust_base=base)).loop
    assert max(lp.deviation) < 1e-3


@pytest.mark.parametrize("baseline", ["pid", "lmpc"])
def test_perturbed_hover_recovers(runs: dict, baseline: str) -> None:
    # start 0.1 m off in x, y and z, rolled 5 deg, pitched -5 deg, yawed 15 deg; target (0, 0, 0.5)
    lp = runs[baseline, "hover-perturbed"].loop
    assert lp.deviation[0] == pytest.approx(math.sqrt(3) * 0.1)
    assert lp.failures == 0 and lp.steps_to_converge is not None
    tol = {"pid": 0.02, "lmpc": 1e-3}[baseline]  # m at 3 s (measured 0.011 and 3e-5)
    assert lp.final_deviation < tol
    roll, pitch, yaw = np.degrees(quat_to_euler(lp.x[-1][STATE.q]))
    assert abs(roll) < 1.0 and abs(pitch) < 1.0
    # The firmware's yaw PID turns the nose back within 2 deg; the OCP weights yaw only through
    # Q_qz = 1e-2, so the LMPC turns back slowly (measured: 15 deg -> 10.6 deg in 3 s).
    assert abs(yaw) < {"pid": 2.0, "lmpc": 12.0}[baseline]  # from 15 deg


def test_lmpc_respects_its_input_bounds(runs: dict) -> None:
    lp = runs["lmpc", "setpoint"].loop
    u = np.asarray(lp.u)
    assert u.min() >= 0.0 and u.max() <= 22.0  # krpm, the seed's 0 <= u <= 22
    assert np.isclose(u, 22.0, atol=1e-6).any()  # the upper bound is active at the start
    # a tighter bound binds too, and the QP itself meets it (the projection onto the box is tiny)
    cfg = _cfg("setpoint")
    dyn = runner.build_dynamics(cfg)
    ocp = runner.build_ocp(cfg, dyn)
    x0, x_ref = runner.task_states(cfg)
    u_free = build_linear_mpc(ocp, 20, 0.05).step(x0, x_ref).u
    tight = runner.build_ocp(load_config("dms", "setpoint", "fair", overrides=["ocp.u_max=20.0"]), dyn)
    ctrl = build_linear_mpc(tight, 20, 0.05)
    step = ctrl.step(x0, x_ref)
    assert u_free.max() > 20.5
    assert step.success and step.u.max() <= 20.0 and np.isclose(step.u, 20.0, atol=1e-6).any()
    assert np.all(step.solution.u <= 20.0) and np.all(step.solution.u >= 0.0)
    assert ctrl.solver.last_projection < 1e-4


def test_a_failed_qp_is_never_applied(seed_dynamics: Dynamics) -> None:
    cfg = _cfg("hover")
    ocp = runner.build_ocp(cfg, seed_dynamics)
    ctrl = build_linear_mpc(ocp, 20, 0.05)
    x_ref = hover_state(HOVER)
    fast = hover_state(HOVER)
    fast[STATE.v] = (5.0, 0.0, 0.0)  # beyond |v| <= 3 m/s: no input brings it back in one step
    first = ctrl.step(fast, x_ref)
    assert not first.solution.success and first.solution.status == "primal infeasible", first.solution.status
    assert first.source is InputSource.HOVER
    np.testing.assert_allclose(first.u, seed_dynamics.hover_input())
    ok = ctrl.step(hover_state(HOVER + np.array([0.05, 0.0, 0.0])), x_ref)
    assert ok.success
    failed = ctrl.step(fast, x_ref)
    assert failed.source is InputSource.PREVIOUS_PLAN and failed.solves == 2  # warm, then cold
    np.testing.assert_allclose(failed.u, ok.solution.u[1])


# ---- the PID's signs and the firmware hook ----------------------------------------------------


@pytest.mark.parametrize(
    ("yaw_deg", "target", "pitch_sign", "roll_sign"),
    [
        (0.0, (0.3, 0.0, 0.5), -1, 0),  # +x ahead: nose down (legacy pitch < 0)
        (0.0, (0.0, 0.3, 0.5), 0, -1),  # +y (left): left side down (roll < 0)
        (90.0, (0.3, 0.0, 0.5), 0, 1),  # facing +y, +x is to the right: right side down
    ],
)
def test_position_errors_give_the_right_attitude_targets(
    yaw_deg: float, target: tuple, pitch_sign: int, roll_sign: int
) -> None:
    pid = PositionPid()
    pid.reset(HOVER)
    sp = FirmwareSetpoint(mode_x=AxisMode.ABS, mode_y=AxisMode.ABS, mode_z=AxisMode.ABS, position=target)
    roll, pitch, thrust = pid.update(sp, HOVER, np.zeros(3), yaw_deg)
    assert np.sign(round(pitch, 9)) == pitch_sign and np.sign(round(roll, 9)) == roll_sign
    # velocity setpoint kp_pos * 0.3 m = 0.6 m/s; angle kp_vel * 0.6 + ki_vel * (0.6 * 0.01 s)
    assert max(abs(roll), abs(pitch)) == pytest.approx(0.6 * 25.0 + 1.0 * 0.6 * 0.01)
    assert thrust == pytest.approx(36000.0)  # at the target height, at rest: the thrust base


def test_pid_pitches_nose_down_and_flies_toward_a_target_ahead(seed_dynamics: Dynamics) -> None:
    ctrl = PidBaseline(seed_dynamics)
    plant = Plant(seed_dynamics, PlantConfig(dt=0.001))
    x0, x_ref = hover_state(HOVER), hover_state(HOVER + np.array([0.3, 0.0, 0.0]))
    res = run_closed_loop(ctrl, plant, x0, x_ref, LoopOptions(max_time=0.6, stop_at_tolerance=False))
    x = np.asarray(res.x)
    pitch = np.array([quat_to_euler(q)[1] for q in x[:, STATE.q]])
    assert pitch[:100].max() > math.radians(5)  # right-handed pitch > 0: nose down, within 0.2 s
    assert x[-1, 0] > 0.1 and abs(x[-1, 1]) < 1e-3  # toward +x, not sideways


def test_without_the_gyro_filter_the_rate_loop_is_unstable_on_a_plant_without_rotor_lag() -> None:
    # The rate PIDs' D term (kd = 2.5 at 500 Hz) alternates between the int16 limits when it reads
    # the true rates of a vehicle whose rotors respond at once; the firmware's 80 Hz gyro filter
    # is what keeps the default gains stable there.
    lp = simulate_baseline(_cfg("setpoint"), "pid", pid=PidOptions(gyro_lpf_cutoff=0.0)).loop
    assert lp.stopped.startswith("left the box")


def test_firmware_position_setpoints_need_a_position_controller_and_state() -> None:
    with pytest.raises(ConfigError, match=r"position setpoints need a position controller \(Firmware\("):
        Firmware().handle_position_setpoint(0.0, 0.0, 0.5, 0.0)
    fw = Firmware(motor_time_constant=0.0, position_controller=PositionPid())
    for _ in range(60):
        fw.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    fw.handle_position_setpoint(0.0, 0.0, 0.5, 0.0)
    with pytest.raises(ConfigError, match=r"position setpoints need the position and world velocity in Firmware\.step"):
        fw.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"position setpoint \(x, y, z, yaw_deg\) must be finite numbers"):
        fw.handle_position_setpoint(0.0, float("nan"), 0.5, 0.0)


# ---- errors -------------------------------------------------------------------------------------


def test_bad_input_gives_clear_errors(seed_dynamics: Dynamics) -> None:
    with pytest.raises(ConfigError, match=r"baseline = 'mpc' is unknown; allowed: \['pid', 'lmpc'\]"):
        simulate_baseline(_cfg("hover"), "mpc")
    with pytest.raises(ConfigError, match=r"pid\.pos_x kd"):
        PidOptions(pos_x=(2.0, 0.0, 0.1, 0.0))
    with pytest.raises(ConfigError, match=r"pid\.vel_z"):
        PidOptions(vel_z=(25.0, 15.0))
    with pytest.raises(ConfigError, match=r"pid\.thrust_base"):
        PidOptions(thrust_base=70000.0)
    with pytest.raises(ConfigError, match="unknown pid option"):
        PidOptions().with_values(thrust_bsae=40000.0)
    with pytest.raises(ConfigError, match=r"lmpc\.plugin = 'gurobi' is unknown"):
        QpOptions(plugin="gurobi")
    with pytest.raises(ConfigError, match=r"lmpc\.eps_abs"):
        QpOptions(eps_abs=0.0)
    with pytest.raises(ConfigError, match="state must be 13 finite numbers"):
        PidBaseline(seed_dynamics).step(np.zeros(12), hover_state())
    cfg = _cfg("hover")
    with pytest.raises(ConfigError, match="transcription N"):
        build_linear_mpc(runner.build_ocp(cfg, seed_dynamics), 0, 0.05)
    coarse = Plant(seed_dynamics, PlantConfig(dt=0.003))
    with pytest.raises(ConfigError, match=r"integer multiple of plant\.dt"):
        run_closed_loop(PidBaseline(seed_dynamics), coarse, hover_state(HOVER), hover_state(HOVER))
