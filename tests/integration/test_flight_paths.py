"""The path tasks flown: take-off, approach the path's start, two periods with the reference over the
horizon, hold the path's end point, land; on the in-process simulated Crazyflie (simulated clock).

Each flight goes through :func:`crazympc.crazyflie.flight.fly` with a
:class:`~crazympc.crazyflie.simlink.SimulatedLink` (the virtual Crazyflie's firmware emulation, motor
lag and physics; 5 ms latency each way) and the ``default`` preset's NMPC (real-time iteration) at 50 Hz.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.crazyflie import commands
from crazympc.crazyflie.commands import fly_command
from crazympc.crazyflie.flight import FlightOptions, FlightResult, fly
from crazympc.crazyflie.flight.task import check_flyable, path_window
from crazympc.crazyflie.flightlog import read_flight_log, report_flight
from crazympc.crazyflie.simlink import SimulatedLink
from crazympc.crazyflie.supervisor import Geofence, Observation, Phase, Supervisor
from crazympc.dynamics import hover_state
from crazympc.errors import ConfigError
from crazympc.flight_options import SupervisorConfig
from tests.integration.test_flight_faults import FakeController, _check_stopped_and_logged, _reasons

RATE_HZ = 50.0
#: The path's end point after two periods (circle and figure-8 close on their start; the helix climbs
#: 0.2 m per turn from (0.5, 0, 0.3)).
END_POINTS = {"circle": (0.5, 0.0, 0.5), "figure8": (0.0, 0.0, 0.5), "helix": (0.5, 0.0, 0.7)}


def _fly_path(tmp_path: Path, task: str, fake: bool = False) -> tuple[FlightResult, SimulatedLink]:
    cfg = load_config("dms", task, "default")
    link = SimulatedLink(None, latency=0.005)
    controller = FakeController(link) if fake else None
    log_path = tmp_path / f"{task}.jsonl"
    res = fly(None, cfg, FlightOptions(rate_hz=RATE_HZ), link=link, controller=controller, log_path=log_path)
    _check_stopped_and_logged(res, link, read_flight_log(log_path))
    return res, link


@pytest.mark.timeout(240)
@pytest.mark.parametrize("task", ["circle", "figure8", "helix"])
def test_every_path_task_is_flown_for_two_periods_then_held_and_landed(tmp_path: Path, task: str) -> None:
    res, link = _fly_path(tmp_path, task)
    assert res.succeeded and res.exit_code == 0, _reasons(res)
    targets = [tr.target for tr in res.transitions]
    assert targets[:4] == [Phase.TAKEOFF, Phase.TRACK, Phase.PATH, Phase.TRACK], _reasons(res)
    assert targets[-3:] == [Phase.HOLD, Phase.LAND, Phase.STOPPED] and targets.count(Phase.PATH) == 1
    t_path = res.transitions[2].t
    assert res.transitions[3].t - t_path == pytest.approx(16.0, abs=1.0 / RATE_HZ)  # two periods of 8 s
    assert res.path == task and res.tracked and res.path_time == 16.0 and res.tracking_from_s == 8.0
    # the tracking error over the second period: every cycle of it, well inside the 5 cm bound
    assert res.tracking_samples == pytest.approx(8.0 * RATE_HZ, abs=2)
    assert res.tracking_rmse_m < 0.01 and res.tracking_max_error_m < 0.015
    assert res.tracking_bound_m == 0.05 and res.tracked_within_bound
    log = read_flight_log(res.log_path)
    assert log.header["path"]["path_end_point"] == pytest.approx(END_POINTS[task], abs=1e-9)
    path_cycles = [c for c in log.cycles if c["phase"] == "path"]
    assert path_cycles[0]["path_t"] <= 0.0 < path_cycles[1]["path_t"]  # its sample preceded the path's start
    assert all(c["p_ref"] == c["target"] for c in path_cycles)
    assert all(b["path_t"] > a["path_t"] for a, b in itertools.pairwise(path_cycles))
    # the summary's RMSE is the log's: measured position against the logged reference, in the window
    # (the period the path ended in still measured against it: its last sample is logged in "track")
    window = [c for c in log.cycles if "path_t" in c and 8.0 - 1e-9 <= c["path_t"] <= 16.0 + 1e-9]
    err = [np.linalg.norm(np.subtract(c["x_meas"][:3], c["p_ref"])) for c in window]
    assert len(window) == res.tracking_samples
    assert log.summary["tracking_rmse_m"] == pytest.approx(float(np.sqrt(np.mean(np.square(err)))), rel=1e-12)
    assert log.summary["tracking_max_error_m"] == pytest.approx(max(err), rel=1e-12)
    # it held the path's end point and landed below it
    assert res.deviation_at_land is not None and res.deviation_at_land <= 0.05
    assert np.linalg.norm(np.subtract(res.final_position[:2], END_POINTS[task][:2])) < 0.1
    assert link.sim.vehicle.on_ground
    if task == "helix":  # it climbed with the path: 0.3 m at the start, 0.7 m two turns later
        z = [c["x_meas"][2] for c in path_cycles]
        assert min(z) < 0.33 and max(z) > 0.67


@pytest.mark.timeout(120)
def test_a_path_tracked_outside_the_bound_lands_with_exit_code_1(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # a position-only PD law (no look-ahead) trails the moving reference by far more than 5 cm: it
    # tracks both periods, holds and lands, but the path task did not succeed
    res, _ = _fly_path(tmp_path, "circle", fake=True)
    assert res.tracked and res.held and res.landed and not res.link_lost, _reasons(res)
    assert res.tracking_rmse_m > res.tracking_bound_m == 0.05
    assert not res.tracked_within_bound and not res.succeeded and res.exit_code == 1
    commands._print_flight(res)
    out = capsys.readouterr().out
    assert f"circle: tracked: True; tracking RMSE {1e3 * res.tracking_rmse_m:.1f} mm" in out
    assert "over path time 8-16 s (400 cycles); within the 50 mm bound: False" in out
    paths = report_flight(res.log_path, tmp_path / "report")
    assert sorted(p.name for p in paths) == [
        "adaptation.png",
        "deviation.png",
        "setpoints.png",
        "solve_times.png",
        "tracking.png",
        "trajectory.png",
    ]


@pytest.mark.parametrize(
    ("task", "overrides", "words"),
    [
        ("figure8", ["prediction.delay=0.01"], "prediction.delay = 0.01: the flight path cannot fly"),
        ("hover-perturbed", [], "task.start_rpy_deg = [5.0, -5.0, 15.0] deg (task 'hover-perturbed')"),
        ("setpoint", ["task.hold_time=2"], "task.hold_time = 2 s is the simulation's hold"),
        ("circle", ["task.path_period=4", "task.settle_time=8"], "task.settle_time = 8 s: a flight tracks the path"),
        ("figure8", ["task.path_period=3"], "above the rate bound ocp.rate_max"),
    ],
)
def test_what_the_flight_cannot_fly_is_a_one_line_error_before_take_off(
    tmp_path: Path, capsys: pytest.CaptureFixture, task: str, overrides: list[str], words: str
) -> None:
    code = fly_command("udp://127.0.0.1:1", task=task, overrides=overrides, log_dir=tmp_path, profile_dir=tmp_path)
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1 and words in err, err
    assert not list(tmp_path.glob("*.jsonl"))  # nothing was connected, logged or flown
    link = SimulatedLink(None)
    cfg = load_config("dms", task, "default", overrides=overrides)
    with pytest.raises(ConfigError, match=re.escape(words)):
        fly(None, cfg, FlightOptions(), link=link, log_path=tmp_path / "refused.jsonl")
    assert link.sent == [] and not link.closed and not (tmp_path / "refused.jsonl").exists()


def test_the_set_point_tasks_stay_flyable_and_have_no_path() -> None:
    for task in ("setpoint", "hover"):
        cfg = load_config("dms", task, "default")
        check_flyable(cfg)
        assert path_window(cfg) is None
    # the estimator's motor states and disturbance estimate fly (test_flight_faults.py flies them)
    check_flyable(load_config("dms", "figure8", "default", overrides=["prediction.offset_free=true"]))
    check_flyable(load_config("dms", "setpoint", "default", overrides=["prediction.motor_tau=0.07"]))
    window = path_window(load_config("dms", "helix", "default", overrides=["task.settle_time=4"]))
    assert (window.name, window.path_time, window.tracking_from, window.bound) == ("helix", 16.0, 4.0, 0.05)
    assert window.counts(4.0) and window.counts(16.0) and not window.counts(3.99) and not window.counts(16.01)


def test_the_supervisor_tracks_a_path_for_its_time_then_holds_its_end() -> None:
    sup = Supervisor(SupervisorConfig(hold_time=1.0, task_timeout=5.0), Geofence((-2, -2, -1), (2, 2, 2)), 0.05, 16.0)
    x = hover_state(np.array([0.0, 0.0, 0.5]))

    def at(t: float, dev: float) -> list[tuple[str, str]]:
        return [(tr.source.value, tr.target.value) for tr in sup.check(Observation(t, x, 0.0, deviation=dev))]

    sup.start(0.0)
    assert at(1.0, 0.05) == [("takeoff", "track")]
    assert at(2.0, 0.04) == [("track", "path")] and sup.reached_at == 2.0
    # the path's own 16 s do not count against task_timeout = 5 s, however far it is from a target
    assert all(at(2.0 + k, 1.0) == [] for k in range(1, 16)) and not sup.tracked
    assert at(18.0, 1.0) == [("path", "track")] and sup.tracked
    assert at(19.0, 0.04) == [("track", "hold")]
    assert at(20.0, 0.04) == [("hold", "land")] and sup.held
    with pytest.raises(ConfigError, match="path_time"):
        Supervisor(SupervisorConfig(), Geofence((-1, -1, 0), (1, 1, 1)), 0.05, 0.0)
