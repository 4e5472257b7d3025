"""Trajectory tracking: the paths' kinematics, their feasibility check, the closed loop with a
time-varying reference, and the NMPC against the firmware PID on the figure-8."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from crazympc import runner
from crazympc.baselines.run import simulate_baseline
from crazympc.config import load_config
from crazympc.controller import ControlStep, InputSource
from crazympc.dynamics import STATE, Dynamics, hover_state, quat_to_euler, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.references import Circle, Figure8, Helix, SetPoint, feasibility
from crazympc.sim.closed_loop import LoopOptions, run_closed_loop
from crazympc.sim.plant import Plant
from crazympc.solvers.base import plan_solution
from tests.conftest import seed_box, seed_ocp

YAW = math.radians(30.0)  # a heading that makes the body and world frames differ
PATHS = {
    "circle": Circle(center=(0.1, -0.2, 0.5), radius=0.4, period=6.0, yaw=YAW),
    "figure8": Figure8(center=(0.1, -0.2, 0.5), amplitudes=(0.5, 0.25), period=7.0, yaw=YAW),
    "helix": Helix(center=(0.1, -0.2, 0.3), radius=0.4, period=6.0, yaw=YAW, climb=0.15),
}
TIMES = np.linspace(0.0, 13.0, 27)


# ---- the paths ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PATHS))
def test_paths_repeat_after_one_period(name: str) -> None:
    ref = PATHS[name]
    climb = np.zeros(STATE.size)
    if name == "helix":
        climb[2] = ref.climb  # the helix repeats one turn higher
    for t in TIMES:
        np.testing.assert_allclose(ref.at(t + ref.period), ref.at(t) + climb, atol=1e-12)
        # and not after a fraction of it
        assert np.linalg.norm(ref.at(t + ref.period / 3)[STATE.p] - ref.at(t)[STATE.p]) > 0.1


def test_paths_pass_through_their_stated_points() -> None:
    c = np.array([0.1, -0.2, 0.5])
    circle = PATHS["circle"]
    r, T = circle.radius, circle.period
    for t, offset in ((0, (r, 0, 0)), (T / 4, (0, r, 0)), (T / 2, (-r, 0, 0)), (3 * T / 4, (0, -r, 0))):
        np.testing.assert_allclose(circle.at(t)[STATE.p], c + offset, atol=1e-12)
    f8 = PATHS["figure8"]
    (ax, ay), T = f8.amplitudes, f8.period
    points = (
        (0, (0, 0, 0)),
        (T / 8, (ax / math.sqrt(2), ay, 0)),
        (T / 4, (ax, 0, 0)),
        (3 * T / 8, (ax / math.sqrt(2), -ay, 0)),
        (T / 2, (0, 0, 0)),
        (3 * T / 4, (-ax, 0, 0)),
    )
    for t, offset in points:
        np.testing.assert_allclose(f8.at(t)[STATE.p], c + offset, atol=1e-12)
    helix = PATHS["helix"]
    c_h, r, T, dz = np.array([0.1, -0.2, 0.3]), helix.radius, helix.period, helix.climb
    np.testing.assert_allclose(helix.at(0)[STATE.p], c_h + np.array([r, 0, 0]), atol=1e-12)
    np.testing.assert_allclose(helix.at(T / 4)[STATE.p], c_h + np.array([0, r, dz / 4]), atol=1e-12)
    np.testing.assert_allclose(helix.at(2 * T)[STATE.p], c_h + np.array([r, 0, 2 * dz]), atol=1e-12)
    # a circle keeps its radius, a helix its radius about its axis
    for t in TIMES:
        assert np.linalg.norm(circle.at(t)[:2] - c[:2]) == pytest.approx(r, abs=1e-12)
        assert circle.at(t)[2] == pytest.approx(c[2], abs=1e-12)


@pytest.mark.parametrize("name", sorted(PATHS))
def test_body_velocity_is_the_derivative_of_position_in_the_body_frame(name: str, seed_dynamics: Dynamics) -> None:
    ref = PATHS[name]
    dt = 1e-5
    u_hover = seed_dynamics.hover_input()
    for t in TIMES:
        x = ref.at(t)
        p_dot = (ref.at(t + dt)[STATE.p] - ref.at(t - dt)[STATE.p]) / (2 * dt)  # world frame
        R = rotation_matrix(x[STATE.q])
        np.testing.assert_allclose(x[STATE.v], R.T @ p_dot, atol=1e-8)
        # the dynamics' own kinematics, p_dot = R(q) v, give the path's derivative back
        np.testing.assert_allclose(seed_dynamics.xdot(x, u_hover)[STATE.p], p_dot, atol=1e-8)
        roll, pitch, yaw = quat_to_euler(x[STATE.q])
        assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12) and yaw == pytest.approx(YAW, abs=1e-12)
        assert np.linalg.norm(x[STATE.q]) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_array_equal(x[STATE.w], 0.0)
    # the frame matters: with 30 deg of yaw the world-frame derivative is not the body velocity
    x = ref.at(0.5)
    p_dot = (ref.at(0.5 + dt)[STATE.p] - ref.at(0.5 - dt)[STATE.p]) / (2 * dt)
    assert np.linalg.norm(x[STATE.v] - p_dot) > 0.05


@pytest.mark.parametrize("ref", [*PATHS.values(), SetPoint((-0.5, 0.5, 0.5))], ids=[*PATHS, "setpoint"])
def test_horizon_is_the_reference_at_the_nodes(ref) -> None:
    for t0, N, h in ((0.0, 20, 0.05), (3.7, 5, 0.1), (11.05, 1, 0.01)):
        nodes = ref.horizon(t0, N, h)
        assert nodes.shape == (N + 1, STATE.size)
        for k in range(N + 1):
            np.testing.assert_allclose(nodes[k], ref.at(t0 + k * h), atol=1e-12)


def test_a_set_point_is_the_set_point_tasks_state() -> None:
    target = (-0.5, 0.5, 0.5)
    sp = SetPoint(target)
    for t in (0.0, 1.0, 7.5):
        np.testing.assert_array_equal(sp.at(t), hover_state(target))
    np.testing.assert_array_equal(sp.horizon(2.0, 20, 0.05), np.tile(hover_state(target), (21, 1)))


# ---- feasibility ---------------------------------------------------------------------------------


def test_the_path_tasks_are_feasible_with_their_stated_demands(seed_dynamics: Dynamics) -> None:
    ocp = seed_ocp(seed_dynamics)
    g = seed_dynamics.params.gravity
    for task in ("circle", "figure8", "helix"):
        cfg = runner.check(load_config("dms", task, "fair"))  # the build step's feasibility check
        assert cfg.task.reference() is not None and not cfg.task.stop_at_tolerance
    f8 = Figure8()  # the task's defaults: +-0.6 m by +-0.3 m, 8 s
    demand = feasibility(f8, ocp, duration=f8.period)
    w = 2 * math.pi / f8.period
    (ax, ay) = f8.amplitudes
    np.testing.assert_allclose(demand.velocity, [ax * w, 2 * ay * w, 0.0], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(demand.position_min, [-ax, -ay, 0.5], atol=1e-9)
    np.testing.assert_allclose(demand.position_max, [ax, ay, 0.5], atol=1e-9)
    # small-tilt estimates: rolling for y needs about max |y'''| / g = 8 a_y w^3 / g, pitching for x
    # a_x w^3 / g; the tilt is at least that of the largest y acceleration alone, 4 a_y w^2 / g, and
    # at most that of both axes' largest accelerations at once
    assert demand.rate[0] == pytest.approx(8 * ay * w**3 / g, rel=0.02)
    assert demand.rate[1] == pytest.approx(ax * w**3 / g, rel=0.02)
    assert math.atan(4 * ay * w**2 / g) <= demand.tilt <= math.atan(math.hypot(ax * w**2, 4 * ay * w**2) / g)
    assert demand.rate.max() < 0.25 * 0.5 and demand.velocity.max() < 0.2 * 3.0  # comfortably inside


def test_feasibility_rejects_a_path_naming_the_bound(seed_dynamics: Dynamics) -> None:
    ocp = seed_ocp(seed_dynamics)
    with pytest.raises(ConfigError, match=r"position box.*x spans \[-1\.2, 1\.2\] m.*\[-1, 1\] m"):
        feasibility(Circle(radius=1.2), ocp)
    with pytest.raises(ConfigError, match=r"z spans \[0\.3, 1\.1\] m"):
        feasibility(Helix(climb=0.4), ocp, duration=16.0)  # two turns of 0.4 m from 0.3 m
    feasibility(Helix(climb=0.4), ocp, duration=8.0)  # one turn stays inside
    with pytest.raises(ConfigError, match=r"body rate \|wx\| of about 2\.\d+ rad/s.*rate_max = 0\.5 rad/s"):
        feasibility(Figure8(period=3.0), ocp)  # fast: rolling back and forth for the lobes
    x_min, x_max = seed_box()
    slow_box = seed_ocp(
        seed_dynamics, x_min=np.r_[x_min[:7], [-0.3] * 3, x_min[10:]], x_max=np.r_[x_max[:7], [0.3] * 3, x_max[10:]]
    )
    with pytest.raises(ConfigError, match=r"\|vx\| of 0\.471 m/s.*velocity_max = 0\.3 m/s"):
        feasibility(Figure8(), slow_box)
    # rotors 0.02 % above the weight; the 0.5 m, 8 s circle needs 0.05 % more (its centripetal 0.31 m/s^2)
    weak = seed_ocp(seed_dynamics, u_max=np.full(4, seed_dynamics.params.hover_motor_speed * 1.0001))
    with pytest.raises(ConfigError, match=r"total thrust of .* N .* above .* N of four rotors at ocp.u_max"):
        feasibility(Helix(climb=0.0, radius=0.5), weak)


def test_bad_path_settings_give_config_errors_naming_the_key() -> None:
    cases = {
        "task.path_period": ("figure8", ["task.path_period=3"]),  # too fast for the rate bound
        "task.path_climb": ("helix", ["task.path_climb=0.6"]),  # climbs out of the box
        "task.path_radius": ("circle", ["task.path_radius=-0.5"]),
        "task.path_amplitudes": ("figure8", ["task.path_amplitudes=[0.5]"]),
        "task.path_center": ("circle", ["task.path_center=[0.7, 0.0, 0.5]"]),  # 0.7 + 0.5 > 1
        "task.settle_time": ("figure8", ["task.settle_time=16"]),
        "task.stop_at_tolerance": ("circle", ["task.stop_at_tolerance=true"]),
        "task.path": ("setpoint", ["task.path=spiral"]),
    }
    for key, (task, overrides) in cases.items():
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            runner.check(load_config("dms", task, "fair", overrides=overrides))
    with pytest.raises(ConfigError, match=r"rate_max = 0\.5 rad/s"):
        runner.check(load_config("dms", "figure8", "fair", overrides=["task.path_period=3"]))


# ---- the closed loop with a time-varying reference -----------------------------------------------


class Recorder:
    """A controller that applies the hover input and records the reference it is given."""

    def __init__(self, dynamics: Dynamics, h: float, N: int | None = None):
        self.dynamics, self.h, self.seen = dynamics, h, []
        if N is not None:
            self.nlp = SimpleNamespace(N=N, h=h)

    def reset(self) -> None:
        self.seen.clear()

    def step(self, x: np.ndarray, x_ref: np.ndarray) -> ControlStep:
        self.seen.append(np.array(x_ref))
        u = self.dynamics.hover_input()
        sol = plan_solution(x[None, :], u[None, :], True, "hover", 0, 0.0, 0.0, float("nan"))
        return ControlStep(u, InputSource.SOLUTION, sol, 1, 0.0, 0.0)  # type: ignore[arg-type]


@pytest.mark.parametrize("N", [None, 6])
def test_the_loop_hands_out_the_reference_and_measures_against_it(seed_dynamics: Dynamics, N: int | None) -> None:
    ref = PATHS["figure8"]
    ctrl = Recorder(seed_dynamics, 0.05, N)
    lp = run_closed_loop(
        ctrl,
        Plant(seed_dynamics),
        hover_state((0.1, -0.2, 0.5)),
        ref,
        LoopOptions(max_time=0.5, stop_at_tolerance=False),
    )
    assert lp.steps == 10 and lp.reference is ref
    for k, seen in enumerate(ctrl.seen):
        want = ref.at(k * 0.05) if N is None else ref.horizon(k * 0.05, N, 0.05)
        np.testing.assert_array_equal(seen, want)
    for t, x, p_ref, d in zip(lp.t, lp.x, lp.p_ref, lp.deviation, strict=True):
        np.testing.assert_array_equal(p_ref, ref.at(t)[STATE.p])
        assert d == pytest.approx(np.linalg.norm(x[STATE.p] - p_ref), abs=1e-15)
    # the window: states from t = 0.2 s on (7 of 11), the RMS and the largest of their deviations
    e = np.asarray(lp.deviation)[4:]
    assert lp.tracking_rmse(0.2) == pytest.approx(math.sqrt(np.mean(e**2)))
    assert lp.max_tracking_error(0.2) == pytest.approx(e.max())
    assert lp.tracking_rmse(1.0) is None


def test_a_set_point_reference_runs_as_the_set_point_state(seed_dynamics: Dynamics) -> None:
    # The set-point task through both forms of the reference: the same run, bit for bit.
    cfg = load_config("dms", "setpoint", "fair", overrides=["task.max_time=0.5"])
    x0, x_ref = runner.task_states(cfg)
    assert isinstance(runner.task_reference(cfg), np.ndarray)
    runs = []
    for reference in (x_ref, SetPoint(cfg.task.target)):
        nlp = runner.build_transcription(cfg).transcribe(runner.build_ocp(cfg, seed_dynamics))
        runs.append(
            run_closed_loop(
                runner.build_controller(cfg, nlp), runner.build_plant(cfg), x0, reference, runner.loop_options(cfg)
            )
        )
    array, setpoint = runs
    assert array.reference is None and setpoint.reference is not None
    np.testing.assert_array_equal(np.asarray(array.x), np.asarray(setpoint.x))
    np.testing.assert_array_equal(np.asarray(array.u), np.asarray(setpoint.u))
    assert array.deviation == setpoint.deviation and array.stopped == setpoint.stopped
    np.testing.assert_array_equal(np.asarray(array.p_ref), np.tile(cfg.task.target, (array.steps + 1, 1)))
    s = runner.simulate(cfg).summary()
    assert s["tracking_rmse_m"] is None and s["tracking_from_s"] is None
    assert s["final_deviation_m"] == array.final_deviation


# ---- NMPC against the firmware PID on the figure-8 -----------------------------------------------

#: One full figure-8 (8 s) measured after 2 s of catching up from rest at the start point.
FIGURE8 = ["task.max_time=10.0", "task.settle_time=2.0"]


@pytest.fixture(scope="module")
def figure8_runs() -> dict:
    return {
        "nmpc": runner.simulate(load_config("dms", "figure8", "fair", overrides=FIGURE8)),
        "rti": runner.simulate(load_config("dms", "figure8", "fair", overrides=[*FIGURE8, "solver.backend=rti"])),
        "pid": simulate_baseline(load_config("dms", "figure8", "fair", overrides=FIGURE8), "pid"),
    }


@pytest.mark.slow
def test_nmpc_tracks_the_figure8_better_than_the_firmware_pid(figure8_runs: dict) -> None:
    nmpc, pid = figure8_runs["nmpc"].summary(), figure8_runs["pid"].summary()
    for s in (nmpc, pid):
        assert s["task"] == "figure8" and s["stopped"] == "max time" and s["failures"] == 0
        assert s["tracking_from_s"] == 2.0
    assert figure8_runs["nmpc"].loop.steps == 200 and figure8_runs["pid"].loop.steps == 5000  # 50 ms and 2 ms
    # measured: NMPC RMSE 0.4 mm, max 1.4 mm; PID RMSE 0.22 m, max 0.32 m (its position loop only
    # sees the current set-point: it lags the moving reference by about |v| / kp = 0.47 / 2 s)
    assert nmpc["tracking_rmse_m"] < 0.005 and nmpc["tracking_max_error_m"] < 0.01
    assert 0.1 < pid["tracking_rmse_m"] < 0.4
    assert nmpc["tracking_rmse_m"] < 0.1 * pid["tracking_rmse_m"]
    assert nmpc["inside_box"] and pid["inside_box"]
    lp = figure8_runs["nmpc"].loop
    assert lp.tracking_rmse(2.0) == nmpc["tracking_rmse_m"]
    # the reference recorded is the figure-8's
    ref = Figure8()
    np.testing.assert_allclose(np.asarray(lp.p_ref), [ref.at(t)[STATE.p] for t in lp.t], atol=1e-15)


@pytest.mark.slow
def test_rti_tracks_the_reference_of_the_current_step(figure8_runs: dict) -> None:
    # The RTI backend prepares each QP with the previous step's references; fed back on that QP,
    # it would lag the figure-8 by one period (measured RMSE 0.024 m = 0.47 m/s * 0.05 s).
    rti, nmpc = figure8_runs["rti"].summary(), figure8_runs["nmpc"].summary()
    assert rti["backend"] == "rti" and rti["failures"] == 0
    assert rti["tracking_rmse_m"] == pytest.approx(nmpc["tracking_rmse_m"], rel=0.1, abs=2e-4)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["circle", "helix"])
def test_nmpc_tracks_the_circle_and_the_helix(task: str) -> None:
    run = runner.simulate(load_config("dms", task, "fair", overrides=["task.max_time=3.0", "task.settle_time=2.0"]))
    s = run.summary()
    assert s["failures"] == 0 and s["inside_box"] and s["stopped"] == "max time"
    assert s["tracking_rmse_m"] < 0.005  # m (measured over the second turn of the task: 5e-5 m)
    p_end = run.loop.x[-1][STATE.p]
    np.testing.assert_allclose(p_end, run.loop.p_ref[-1], atol=0.005)
    if task == "helix":  # it climbed with the path: 0.2 m per 8 s turn
        assert p_end[2] == pytest.approx(0.3 + 0.2 * 3.0 / 8.0, abs=0.005)
