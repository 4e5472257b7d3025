"""`identify`: thrust scale, motor lag, latency and inertia scale recovered from simulated flight and
calibration logs of vehicles with known parameters (the virtual Crazyflie's firmware and physics in
simulated time, and the project's plant with realism options); what a log cannot excite is said so;
the written profile round-trips."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from crazympc.config import load_config
from crazympc.crazyflie.calibration import ThrustSteps, VehicleProfile, calibrate, find_profile
from crazympc.crazyflie.commands import identify_command
from crazympc.crazyflie.flight import FlightOptions, fly
from crazympc.crazyflie.identify import IdentificationError, identified_profile, identify
from crazympc.crazyflie.simlink import SimulatedLink
from crazympc.errors import ConfigError
from crazympc.flight_options import SupervisorConfig
from crazympc.virtual_cf.vehicle import VehicleConfig

pytestmark = pytest.mark.timeout(120)

LATENCY = 0.005  # s, each way: the simulated link's transport delay
#: (mass factor, motor lag): a 15 % heavier vehicle with fast motors, a nominal one with slow motors.
VEHICLES = [(1.15, 0.05), (1.0, 0.1)]
IDS = ["15% heavier, tau 0.05 s", "nominal, tau 0.1 s"]


def _vehicle(mass_factor: float, tau: float) -> VehicleConfig:
    return VehicleConfig(mass=0.033 * mass_factor, motor_time_constant=tau)


def _calibration_log(tmp_path: Path, mass_factor: float, tau: float) -> Path:
    link = SimulatedLink(_vehicle(mass_factor, tau), latency=LATENCY, uri="udp://127.0.0.1:19850")
    log = tmp_path / "calibration.jsonl"
    calibrate(None, link=link, profile_dir=tmp_path, log_path=log)
    return log


def _flight_log(tmp_path: Path, mass_factor: float, tau: float) -> Path:
    cfg = load_config("dms", "setpoint", "fair")
    link = SimulatedLink(_vehicle(mass_factor, tau), latency=LATENCY)
    log = tmp_path / "flight.jsonl"
    options = FlightOptions(rate_hz=20.0, supervisor=SupervisorConfig(hold_time=1.0))  # IPOPT: a low rate
    res = fly(None, cfg, options, link=link, log_path=log)
    assert res.succeeded
    return log


@pytest.mark.parametrize(("mass_factor", "tau"), VEHICLES, ids=IDS)
def test_identify_recovers_thrust_scale_and_motor_lag_from_a_flight_log(
    tmp_path: Path, mass_factor: float, tau: float
) -> None:
    log = _flight_log(tmp_path, mass_factor, tau)
    res = identify([log], latency=LATENCY)
    k, lag = res.estimates["thrust_scale"], res.estimates["motor_time_constant"]
    assert k.excited and lag.excited
    assert k.value == pytest.approx(1.0 / mass_factor, rel=0.03)  # the map's force per command over 1.15 m
    assert abs(lag.value - tau) < 0.010
    assert 0 < k.std < 0.01 and 0 < lag.std < 0.01
    # the latency estimated instead: the link's 5 ms; the NMPC's plans move the attitude enough for the
    # inertia scale (J/m over J0/m0 = 1/1.15 for the heavier vehicle)
    est = identify([log]).estimates
    assert est["latency"].excited and abs(est["latency"].value - LATENCY) < 0.0015
    assert est["thrust_scale"].value == pytest.approx(1.0 / mass_factor, rel=0.03)
    assert abs(est["motor_time_constant"].value - tau) < 0.010
    assert est["inertia_scale"].excited and est["inertia_scale"].value == pytest.approx(1.0 / mass_factor, rel=0.03)


@pytest.mark.parametrize(("mass_factor", "tau"), VEHICLES, ids=IDS)
def test_a_hover_calibration_log_identifies_thrust_and_lag_but_not_horizontal_drag(
    tmp_path: Path, mass_factor: float, tau: float
) -> None:
    res = identify([_calibration_log(tmp_path, mass_factor, tau)], latency=LATENCY)
    k, lag = res.estimates["thrust_scale"], res.estimates["motor_time_constant"]
    assert k.value == pytest.approx(1.0 / mass_factor, rel=0.03) and abs(lag.value - tau) < 0.010
    drag = res.estimates["drag_xy"]  # hovering on the vertical only: nothing moves horizontally
    assert not drag.excited and drag.value == 0.0 and math.isinf(drag.std)
    assert res.not_excited == ("drag_xy", "inertia_scale")  # no attitude steps: the inertia is not seen
    assert "drag_xy: not excited" in res.report() and "inertia_scale: not excited (no attitude steps" in res.report()
    assert math.isinf(res.estimates["inertia_scale"].std) and res.estimates["inertia_scale"].value == 1.0
    # the hover command the thrust scale implies is the one the calibration measured
    cal = find_profile(profile=tmp_path / "udp-127.0.0.1-19850.toml")
    assert cal is not None and res.hover_command == pytest.approx(cal.hover_command, rel=0.01)


def test_on_a_noisy_estimate_the_lag_needs_the_thrust_steps(tmp_path: Path) -> None:
    vehicle = _vehicle(1.15, 0.05).with_values(noise_position=0.002, noise_velocity=0.005, noise_attitude=0.002)
    logs = {}
    for steps in (None, ThrustSteps()):
        logs[steps] = tmp_path / f"calibration_{steps is not None}.jsonl"
        calibrate(None, link=SimulatedLink(vehicle, latency=LATENCY), log_path=logs[steps], save=False, steps=steps)
    plain = identify([logs[None]], latency=LATENCY)
    lag = plain.estimates["motor_time_constant"]
    assert not lag.excited and lag.std > 0.01 and lag.value == lag.prior == 0.07  # kept, not a noisy estimate
    assert plain.estimates["thrust_scale"].value == pytest.approx(1 / 1.15, rel=0.03)
    stepped = identify([logs[ThrustSteps()]], latency=LATENCY)
    lag = stepped.estimates["motor_time_constant"]
    assert lag.excited and abs(lag.value - 0.05) < 0.010
    assert stepped.estimates["thrust_scale"].value == pytest.approx(1 / 1.15, rel=0.03)


def test_thrust_steps_are_validated() -> None:
    with pytest.raises(ConfigError, match="amplitude in"):
        ThrustSteps(amplitude=0.5)
    with pytest.raises(ConfigError, match="period and duration"):
        ThrustSteps(period=0.0)
    steps = ThrustSteps(amplitude=0.1, period=0.4, duration=2.0)
    assert [steps.force(t, 0.3) for t in (-0.1, 0.1, 0.3, 2.0)] == pytest.approx([0.0, 0.03, -0.03, 0.0])


def test_the_identified_profile_round_trips_and_old_profiles_still_load(tmp_path: Path) -> None:
    log = _calibration_log(tmp_path, 1.15, 0.05)
    cal_path = tmp_path / "udp-127.0.0.1-19850.toml"
    old = VehicleProfile.load(cal_path)  # a calibration's profile: no identified fields
    assert old.thrust_scale is None and old.not_excited == () and "thrust_scale" not in cal_path.read_text()
    profile = identified_profile(identify([log], latency=LATENCY), old)
    assert profile.hover_command == old.hover_command and profile.name == old.name
    path = profile.save(tmp_path / "out")
    back = find_profile(profile=path)
    assert back == profile
    assert back is not None and back.not_excited == ("drag_xy", "inertia_scale")
    assert math.isinf(back.drag_xy_std or 0.0) and math.isinf(back.inertia_scale_std or 0.0)
    assert back.motor_time_constant == pytest.approx(0.05, abs=0.01)
    assert find_profile("udp://127.0.0.1:19850", folder=tmp_path) == old
    # fly reads it as it reads a calibration's: the calibrated map holds the heavier vehicle
    cfg = load_config("dms", "hover", "fair")
    options = FlightOptions(rate_hz=20.0, supervisor=SupervisorConfig(hold_time=1.0))
    link = SimulatedLink(_vehicle(1.15, 0.05), latency=LATENCY)
    flight = fly(None, cfg, options, link=link, profile=back, log_path=tmp_path / "hover.jsonl")
    assert flight.succeeded and flight.thrust_map.startswith("calibrated")
    assert flight.thrust_correction == pytest.approx(1.0, abs=0.03)


def test_identify_command_prints_the_estimates_and_writes_the_profile(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    log = _calibration_log(tmp_path, 1.0, 0.1)
    out = tmp_path / "vehicles" / "cf1.toml"
    assert identify_command([log], out=out, base_profile=tmp_path / "udp-127.0.0.1-19850.toml", latency=LATENCY) == 0
    printed = capsys.readouterr().out
    assert "thrust_scale = " in printed and "drag_xy: not excited" in printed and str(out) in printed
    profile = find_profile(profile=out)
    assert profile is not None and profile.name == "cf1" and profile.uri == "udp://127.0.0.1:19850"
    assert profile.thrust_scale == pytest.approx(1.0, rel=0.03)
    # a new profile without a base: the hover command is the identified one
    assert identify_command([log], out=tmp_path / "new.toml", latency=LATENCY) == 0
    new = find_profile(profile=tmp_path / "new.toml")
    assert new is not None and new.hover_command == pytest.approx(profile.hover_command, rel=0.01)


def test_bad_identify_arguments_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert identify_command([tmp_path / "missing.jsonl"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: flight log") and "cannot be read" in err and err.count("\n") == 1
    empty = tmp_path / "empty.jsonl"
    empty.write_text('{"type": "header", "format": 1}\n')
    with pytest.raises(IdentificationError, match="fewer than 3 cycles"):
        identify([empty])
    assert identify_command([empty], out=tmp_path / "x.txt") == 2
    assert "fewer than 3 cycles" in capsys.readouterr().err
    with pytest.raises(IdentificationError, match="at least one flight log"):
        identify([])
