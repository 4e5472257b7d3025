"""The flight loop under every supervisor rule, on the in-process simulated Crazyflie (simulated clock).

Each flight goes through :func:`crazympc.crazyflie.flight.fly` with a
:class:`~crazympc.crazyflie.simlink.SimulatedLink` (the virtual Crazyflie's firmware emulation and
physics, the stateEstimateZ encoding, the rpyt wire format) and ends with the motors stopped (the last
setpoint has thrust 0) and a complete log on disk (every cycle line parses, one per cycle, the summary
and every transition with its reason are there). A fake controller (a PD law dressed as a plan) stands
in for the NMPC where the fault is the controller's; the thrust-correction flights use the real NMPC.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.controller import ControlStep, InputSource
from crazympc.crazyflie.flight import FlightOptions, FlightResult, fly
from crazympc.crazyflie.flightlog import FlightLog, read_flight_log
from crazympc.crazyflie.hover import HoverController
from crazympc.crazyflie.simlink import LinkFaults, SimulatedLink
from crazympc.crazyflie.supervisor import Phase
from crazympc.dynamics import STATE, euler_to_quat, quat_to_euler
from crazympc.firmware.firmware import SupervisorState
from crazympc.flight_options import AdaptationOptions, SupervisorConfig
from crazympc.runner import build_dynamics
from crazympc.setpoint import FW_2025_09_THRUST_MAX, inputs_for_thrust
from crazympc.virtual_cf.vehicle import VehicleConfig

CFG = load_config("dms", "setpoint", "fair")
FAULT_AT = 1.5  # s after connecting: airborne, tracking


class FakeController:
    """A PD position law returned as a 'plan' (constant attitude and thrust), with injectable faults.

    Args:
        link: The simulated link (its clock times the faults).
        fail_from: Solves fail from this time on (s after connecting).
        slow_from, slow_cost: From this time on every solve takes ``slow_cost`` simulated seconds.
        offset: Added to the reference position (drives the vehicle out of the geofence).
    """

    def __init__(
        self,
        link: SimulatedLink,
        fail_from: float | None = None,
        slow_from: float | None = None,
        slow_cost: float = 0.0,
        offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ):
        self.link = link
        self.dyn = build_dynamics(CFG)
        self.nlp = SimpleNamespace(h=0.05, N=20)
        self.h = self.nlp.h
        self.hover = HoverController(self.dyn.params.mass)
        self.fail_from, self.slow_from, self.slow_cost = fail_from, slow_from, slow_cost
        self.offset = np.asarray(offset, dtype=float)
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    def step(self, x: np.ndarray, x_ref: np.ndarray) -> ControlStep:
        self.calls += 1
        t = self.link.since_connect
        ref = x_ref if x_ref.ndim == 1 else x_ref[0]
        cmd = self.hover.update(x, ref[STATE.p] + self.offset, 0.0, integrate=False)
        plan_x = np.tile(x, (self.nlp.N + 1, 1))
        plan_x[1:, STATE.q] = euler_to_quat(cmd.roll, cmd.pitch, quat_to_euler(x[STATE.q])[2])
        plan_x[1:, STATE.w] = 0.0
        plan_u = np.tile(inputs_for_thrust(cmd.total_force, self.dyn), (self.nlp.N, 1))
        ok = self.fail_from is None or t < self.fail_from
        cost = self.slow_cost if self.slow_from is not None and t >= self.slow_from else 0.0
        sol = SimpleNamespace(x=plan_x, u=plan_u, success=ok, status="Solve_Succeeded" if ok else "Infeasible")
        source = InputSource.SOLUTION if ok else InputSource.HOVER
        return ControlStep(plan_u[0], source, sol, 1, cost, cost)  # type: ignore[arg-type]


def _fly(
    tmp_path: Path,
    faults: LinkFaults | None = None,
    vehicle: VehicleConfig | None = None,
    fake: dict | None = None,
    real_nmpc: bool = False,
) -> tuple[FlightResult, SimulatedLink, FlightLog]:
    link = SimulatedLink(vehicle, faults, latency=0.005)
    link.clock.solve_cost = lambda step, wall: float(getattr(step, "t_wall", 0.0)) if not real_nmpc else 0.0
    controller = None if real_nmpc else FakeController(link, **(fake or {}))
    options = FlightOptions(rate_hz=20.0, supervisor=SupervisorConfig(hold_time=1.0))
    log_path = tmp_path / "flight.jsonl"
    res = fly(None, CFG, options, link=link, controller=controller, log_path=log_path)
    log = read_flight_log(log_path)
    _check_stopped_and_logged(res, link, log)
    return res, link, log


def _check_stopped_and_logged(res: FlightResult, link: SimulatedLink, log: FlightLog) -> None:
    assert res.phase is Phase.STOPPED
    assert link.sent[-1][1].thrust == 0  # motors stopped (or the attempt, once the link is gone)
    assert link.closed
    assert not log.truncated and log.header is not None and log.summary is not None and log.start is not None
    assert len(log.cycles) == res.cycles and [c["k"] for c in log.cycles] == list(range(res.cycles))
    logged = [(tr["from"], tr["to"], tr["reason"]) for tr in log.transitions()]
    assert logged == [(tr.source.value, tr.target.value, tr.reason) for tr in res.transitions]
    assert all(tr.reason for tr in res.transitions)
    assert log.cycles[-1]["setpoint"]["thrust"] == 0 and log.cycles[-1]["phase"] == "stopped"
    for line in log.path.read_text().splitlines():
        assert line.startswith("{") and line.endswith("}")


def _reasons(res: FlightResult) -> list[str]:
    return [f"{tr.source.value}->{tr.target.value}: {tr.reason}" for tr in res.transitions]


@pytest.mark.timeout(60)
def test_nominal_flight_takes_off_tracks_holds_and_lands(tmp_path: Path) -> None:
    res, link, log = _fly(tmp_path)
    assert res.succeeded and res.exit_code == 0, _reasons(res)
    assert [tr.target for tr in res.transitions] == [Phase.TAKEOFF, Phase.TRACK, Phase.HOLD, Phase.LAND, Phase.STOPPED]
    assert res.deviation_at_land is not None and res.deviation_at_land <= 0.05
    assert res.final_position[2] < 0.06 and link.sim.vehicle.on_ground
    assert log.cycles[0]["source"] == "solution" and link.sent[0][1].thrust == 0  # the unlock
    # zero setpoints kept going until the firmware stopped counting the vehicle as flying: not locked
    link.sim.run(3.0)
    assert link.sim.firmware.supervisor_state is SupervisorState.READY_TO_FLY


@pytest.mark.timeout(60)
def test_geofence_breach_lands_in_place(tmp_path: Path) -> None:
    res, link, _ = _fly(tmp_path, fake={"offset": (2.0, 0.0, 0.0)})
    land = next(tr for tr in res.transitions if tr.target is Phase.LAND)
    assert "geofence" in land.reason and land.land_mode.value == "safe", _reasons(res)
    assert res.landed and res.exit_code == 1 and link.sim.vehicle.on_ground
    assert link.sim.vehicle.state[0] > 1.3  # it landed where it was, outside the fence


@pytest.mark.timeout(60)
def test_solver_failure_falls_back_to_the_previous_plan_then_hover_then_lands(tmp_path: Path) -> None:
    res, link, log = _fly(tmp_path, fake={"fail_from": FAULT_AT})
    events = [e for c in log.cycles for e in c["events"]]
    assert [e["mode"] for e in events] == ["previous_plan", "hover", "safe_land"]
    assert all("solver failure: Infeasible" in e["reason"] for e in events)
    land = next(tr for tr in res.transitions if tr.target is Phase.LAND)
    assert "no usable NMPC plan" in land.reason and "Infeasible" in land.reason, _reasons(res)
    assert res.failures > 0 and res.landed and link.sim.vehicle.on_ground
    t_fail = next(c["t"] for c in log.cycles if c.get("solver_success") is False)
    t_land = next(c["t"] for c in log.cycles if c["phase"] == "land")
    assert 1.4 <= t_land - t_fail <= 1.6  # the last good plan + max_plan_age 0.5 s + max_hover_time 1.0 s


@pytest.mark.timeout(60)
def test_solves_longer_than_the_period_use_the_previous_plan(tmp_path: Path) -> None:
    # every solve takes 80 ms of a 50 ms period: none is applied in its own period; the late plans
    # keep being sampled at the current time and the flight completes
    res, _, log = _fly(tmp_path, fake={"slow_from": FAULT_AT, "slow_cost": 0.08})
    late = [c for c in log.cycles if c["t"] > FAULT_AT + 0.5 and c["phase"] in ("track", "hold")]
    assert late and all(c["source"] == "previous_plan" for c in late)
    assert res.overruns > 0 and res.succeeded, _reasons(res)


@pytest.mark.timeout(60)
def test_a_solve_that_never_returns_in_time_ends_in_hover_then_landing(tmp_path: Path) -> None:
    res, link, log = _fly(tmp_path, fake={"slow_from": FAULT_AT, "slow_cost": 5.0})
    sources = [c["source"] for c in log.cycles if c["t"] > FAULT_AT]
    assert sources[0] == "previous_plan" and "hover" in sources and "safe_land" in sources
    land = next(tr for tr in res.transitions if tr.target is Phase.LAND)
    assert "no usable NMPC plan" in land.reason and "still running" in land.reason, _reasons(res)
    assert res.landed and link.sim.vehicle.on_ground


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("fault", "words"), [("stale_from", "stale"), ("nan_from", "not finite")])
def test_stale_or_nan_state_lands_blind(tmp_path: Path, fault: str, words: str) -> None:
    res, link, log = _fly(tmp_path, faults=LinkFaults(**{fault: FAULT_AT}))
    land = next(tr for tr in res.transitions if tr.target is Phase.LAND)
    assert words in land.reason and land.land_mode.value == "blind", _reasons(res)
    assert "blind descent" in res.stop_reason and res.landed
    blind = [c for c in log.cycles if c["source"] == "blind_land"]
    assert blind and all(c["setpoint"]["roll_deg"] == 0 and c["setpoint"]["pitch_deg"] == 0 for c in blind)
    thrusts = [c["setpoint"]["thrust"] for c in blind]
    assert thrusts == sorted(thrusts, reverse=True)  # ramped down below hover
    link.sim.run(1.0)
    assert link.sim.vehicle.on_ground and link.sim.vehicle.state[2] == 0.0


@pytest.mark.timeout(60)
def test_low_battery_lands(tmp_path: Path) -> None:
    res, link, _ = _fly(tmp_path, faults=LinkFaults(battery_from=(FAULT_AT, 3.0)))
    land = next(tr for tr in res.transitions if tr.target is Phase.LAND)
    assert "battery 3.00 V below 3.10 V" in land.reason and land.land_mode.value == "nmpc", _reasons(res)
    assert res.landed and not res.held and res.exit_code == 1 and link.sim.vehicle.on_ground


@pytest.mark.timeout(60)
def test_ctrl_c_lands_and_a_second_one_stops_the_motors(tmp_path: Path) -> None:
    res, link, _ = _fly(tmp_path, faults=LinkFaults(interrupt_at=(FAULT_AT,)))
    land = next(tr for tr in res.transitions if tr.target is Phase.LAND)
    assert "Ctrl-C" in land.reason and land.land_mode.value == "safe", _reasons(res)
    assert res.landed and link.sim.vehicle.on_ground
    res, link, _ = _fly(tmp_path, faults=LinkFaults(interrupt_at=(FAULT_AT, FAULT_AT + 0.2)))
    assert "second Ctrl-C" in res.stop_reason and not res.landed, _reasons(res)
    assert res.transitions[-2].target is Phase.LAND


@pytest.mark.timeout(60)
def test_link_loss_stops_cleanly_and_the_firmware_watchdog_cuts_the_motors(tmp_path: Path) -> None:
    res, link, _ = _fly(tmp_path, faults=LinkFaults(lost_at=FAULT_AT))
    assert res.link_lost and res.exit_code == 2 and "link lost: simulated link loss" in res.stop_reason
    assert res.transitions[-1].source is Phase.TRACK  # no landing possible: nothing can be sent
    n_sent = len(link.sent)
    link.sim.run(2.5)  # the vehicle is on its own: level-out after 0.5 s, motors off after 2 s
    fw = link.sim.firmware
    assert fw.supervisor_state is SupervisorState.LOCKED and not fw.motor_commands.any()
    assert len(link.sent) == n_sent


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("mass_factor", "thrust_max", "expected"),
    [(1.15, 0.12, 1.15), (1.15, 0.144, 1.15 / 1.2)],
    ids=["15% heavier", "15% heavier, thrust map 20% stronger"],
)
def test_online_thrust_correction_with_the_real_nmpc(
    tmp_path: Path, mass_factor: float, thrust_max: float, expected: float
) -> None:
    vehicle = VehicleConfig(mass=0.033 * mass_factor, thrust_max=thrust_max)
    res, _, log = _fly(tmp_path, vehicle=vehicle, real_nmpc=True)
    assert res.succeeded, _reasons(res)
    assert res.thrust_correction == pytest.approx(expected, rel=0.03)
    assert res.thrust_map.startswith("fw_2025_09")
    corr = [c["thrust_correction"] for c in log.cycles]
    assert corr[0] == 1.0 and math.isclose(max(abs(c - 1.0) for c in corr), abs(expected - 1.0), rel_tol=0.3)


@pytest.mark.timeout(60)
def test_a_real_sigint_is_counted_and_lands(tmp_path: Path) -> None:
    import os
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("SIGINT is handled in the main thread only")
    link = SimulatedLink(None, latency=0.005)
    fake = FakeController(link)
    real_step = fake.step
    raised: list[float] = []

    def step_then_interrupt(x: np.ndarray, x_ref: np.ndarray) -> ControlStep:
        if not raised and link.since_connect >= FAULT_AT:  # airborne: a real SIGINT to this process
            raised.append(link.since_connect)
            os.kill(os.getpid(), signal.SIGINT)
        return real_step(x, x_ref)

    fake.step = step_then_interrupt  # type: ignore[method-assign]
    previous = signal.getsignal(signal.SIGINT)
    options = FlightOptions(supervisor=SupervisorConfig(hold_time=5.0))
    res = fly(None, CFG, options, link=link, controller=fake, log_path=tmp_path / "sigint.jsonl")
    assert raised  # the signal went out during the flight (simulated time, not a wall-clock timer)
    assert signal.getsignal(signal.SIGINT) is previous  # the flight's handler is gone again
    land = next(tr for tr in res.transitions if tr.target is Phase.LAND)
    assert "Ctrl-C" in land.reason and res.landed, _reasons(res)
    _check_stopped_and_logged(res, link, read_flight_log(tmp_path / "sigint.jsonl"))


def _height_offset(log: FlightLog) -> float:
    """The mean height error over the last second (50 Hz) before the landing began, m."""
    before = [c for c in log.cycles if c["phase"] in ("track", "hold") and c.get("x_meas") is not None]
    return float(np.mean([c["x_meas"][2] - c["target"][2] for c in before[-50:]]))


@pytest.mark.timeout(240)
def test_offset_free_lag_aware_prediction_flies_a_weaker_vehicle_without_height_offset(tmp_path: Path) -> None:
    """Thrust map 15 % weaker than the model's, the online thrust correction off (so that only the
    prediction options differ): the plain NMPC sags several cm; with ``prediction.offset_free`` and
    ``prediction.motor_tau = 0.07`` the augmented plans fly, the disturbance estimate (stepped at
    50 Hz on h = 0.05 s) finds d_z = g - g / 0.85, and the vehicle reaches, holds and lands."""
    offsets, logs, results = {}, {}, {}
    for name, overrides in (
        ("plain", ["prediction.offset_free=false", "prediction.motor_tau=none"]),
        ("prediction", ["prediction.offset_free=true", "prediction.motor_tau=0.07"]),
    ):
        cfg = load_config("dms", "setpoint", "default", overrides=overrides)
        link = SimulatedLink(VehicleConfig(thrust_max=0.85 * FW_2025_09_THRUST_MAX), latency=0.005)
        link.clock.solve_cost = lambda step, wall: 0.0
        options = FlightOptions(
            rate_hz=50.0, supervisor=SupervisorConfig(hold_time=3.0), adaptation=AdaptationOptions(enabled=False)
        )
        log_path = tmp_path / f"{name}.jsonl"
        res = fly(None, cfg, options, link=link, log_path=log_path)
        log = read_flight_log(log_path)
        _check_stopped_and_logged(res, link, log)
        offsets[name], logs[name], results[name] = _height_offset(log), log, res
        assert link.sim.vehicle.on_ground and res.thrust_correction == 1.0, name
    res, log = results["prediction"], logs["prediction"]
    assert res.succeeded and res.exit_code == 0, _reasons(res)
    assert [tr.target for tr in res.transitions] == [Phase.TAKEOFF, Phase.TRACK, Phase.HOLD, Phase.LAND, Phase.STOPPED]
    assert res.deviation_at_land is not None and res.deviation_at_land <= 0.05
    assert offsets["plain"] < -0.03  # it sags by several cm (measured: 49 mm)
    assert abs(offsets["prediction"]) < 0.003 and abs(offsets["prediction"]) < abs(offsets["plain"]) / 10
    d = [c["disturbance"] for c in log.cycles if c["phase"] == "hold"]
    g = 9.81
    assert d[-1][2] == pytest.approx(g - g / 0.85, rel=0.05) and max(abs(d[-1][0]), abs(d[-1][1])) < 0.1
    assert len(next(c["plan_x1"] for c in log.cycles if c.get("plan_x1") is not None)) == 13 + 4 + 3
    assert "disturbance" not in logs["plain"].cycles[-1]


def test_the_height_integral_is_not_cut_by_the_acceleration_bound():
    """A vehicle 47 % stronger than the guess map (thrust x1.25, mass x0.85) hovers at -3.1 m/s^2 of
    the guess's acceleration, beyond max_accel_z = 3: the integral that absorbs it comes on top of the
    bounded PD part (before, the sum was bounded and the calibration of such a vehicle never settled)."""
    hc = HoverController(0.033, 9.81)
    g = hc.gains
    needed = 9.81 * (1 / 1.47 - 1)  # -3.13 m/s^2
    hc.reset(needed / g.ki_z)
    at_rest = np.r_[0.0, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, np.zeros(6)]
    cmd = hc.update(at_rest, np.array([0.0, 0.0, 0.3]), dt=0.0)
    assert needed < -g.max_accel_z
    assert cmd.total_force == pytest.approx(0.033 * (9.81 + needed))
    far_below = hc.update(at_rest, np.array([0.0, 0.0, 2.3]), dt=0.0)  # the PD part alone is bounded
    assert far_below.total_force == pytest.approx(0.033 * (9.81 + g.max_accel_z + needed))


def test_the_final_zero_setpoints_end_on_a_clock_that_stops_short_of_the_end():
    """A simulated clock in 2 ms ticks accumulates rounding: the end time may lie a rounding error
    past the last tick it can reach. The zero setpoints are counted in periods, so they end."""
    from crazympc.crazyflie.link import send_zero_setpoints

    class TickClock:
        def __init__(self) -> None:
            self.t = 15.572000000000001

        def now(self) -> float:
            return self.t

        def sleep_until(self, t: float) -> None:
            while self.t + 0.002 <= t + 1e-12:
                self.t += 0.002

    link = SimpleNamespace(clock=TickClock(), lost=None, sent=[])
    link.send_setpoint = link.sent.append
    send_zero_setpoints(link, 2.5, period=0.1)
    assert len(link.sent) == 26 and link.clock.t == pytest.approx(15.572 + 2.5, abs=0.0021)
