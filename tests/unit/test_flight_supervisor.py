"""The flight supervisor as a pure state machine, the online thrust correction, the hover controller,
the flight log's writer and crash-tolerant reader, vehicle profiles. No cflib, no sockets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from crazympc.crazyflie.adaptation import AdaptationOptions, ThrustAdaptation
from crazympc.crazyflie.calibration import VehicleProfile, find_profile, profile_name
from crazympc.crazyflie.flightlog import FlightLogWriter, read_flight_log
from crazympc.crazyflie.hover import HoverController
from crazympc.crazyflie.link import decode_quaternion, rotation, state_from_log
from crazympc.crazyflie.supervisor import (
    Geofence,
    InputMode,
    LandMode,
    Observation,
    Phase,
    Supervisor,
)
from crazympc.dynamics import euler_to_quat, hover_state, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.flight_options import CalibrationOptions, FlightOptions, SupervisorConfig

pytestmark = pytest.mark.timeout(30)  # every test here has an outer timeout

CFG = SupervisorConfig(hold_time=1.0)
FENCE = Geofence.from_box(np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.0]), CFG.geofence_margin)
TOL = 0.05


def _supervisor() -> Supervisor:
    return Supervisor(CFG, FENCE, TOL)


def _obs(t: float, p: tuple[float, float, float] = (0.0, 0.0, 0.3), dev: float = 1.0, **kw: object) -> Observation:
    x = hover_state(p)
    args = {"state": x, "state_age": 0.01, "battery": 4.0, "deviation": dev}
    args.update(kw)
    return Observation(t, **args)  # type: ignore[arg-type]


def _flying(phase: Phase = Phase.TRACK) -> Supervisor:
    sup = _supervisor()
    sup.start(0.0)
    sup.check(_obs(0.1, dev=0.05))  # take-off point reached
    assert sup.phase is Phase.TRACK
    if phase is Phase.HOLD:
        sup.check(_obs(0.2, dev=0.01))
    assert sup.phase is phase
    return sup


def test_nominal_sequence() -> None:
    sup = _flying()
    sup.check(_obs(1.0, dev=0.04))
    assert sup.phase is Phase.HOLD and sup.reached_at == 1.0
    sup.check(_obs(1.5, dev=0.06))
    assert sup.phase is Phase.TRACK  # left the tolerance: the hold starts again
    sup.check(_obs(1.6, dev=0.03))
    sup.check(_obs(2.59, dev=0.03))
    assert sup.phase is Phase.HOLD and not sup.held
    sup.check(_obs(2.61, dev=0.03))
    assert sup.phase is Phase.LAND and sup.land_mode is LandMode.NMPC and sup.held
    sup.check(_obs(3.0, p=(0.0, 0.0, 0.2)))
    assert sup.phase is Phase.LAND
    sup.check(_obs(3.5, p=(0.0, 0.0, 0.04)))
    assert sup.phase is Phase.STOPPED and sup.stop_reason.startswith("landed")
    path = [(tr.source.value, tr.target.value) for tr in sup.transitions]
    assert path == [
        ("idle", "takeoff"),
        ("takeoff", "track"),
        ("track", "hold"),
        ("hold", "track"),
        ("track", "hold"),
        ("hold", "land"),
        ("land", "stopped"),
    ]
    assert all(tr.reason for tr in sup.transitions)


@pytest.mark.parametrize(
    ("obs", "mode", "words"),
    [
        (dict(p=(1.4, 0.0, 0.5)), LandMode.SAFE, "geofence"),
        (dict(p=(0.0, 0.0, 1.35)), LandMode.SAFE, "geofence"),
        (dict(state_age=0.5), LandMode.BLIND, "stale"),
        (dict(state=np.full(13, np.nan)), LandMode.BLIND, "not finite"),
        (dict(state=None, state_age=None), LandMode.BLIND, "no state"),
        (dict(interrupts=1), LandMode.SAFE, "Ctrl-C"),
    ],
)
def test_safety_rules_land(obs: dict, mode: LandMode, words: str) -> None:
    for phase in (Phase.TRACK, Phase.HOLD):
        sup = _flying(phase)
        (tr,) = sup.check(_obs(1.0, **obs))
        assert (tr.target, tr.land_mode) == (Phase.LAND, mode) and words in tr.reason


def test_battery_lands_after_the_debounce_only() -> None:
    sup = _flying()
    assert sup.check(_obs(1.0, battery=3.0)) == []
    assert sup.check(_obs(1.2, battery=3.5)) == []  # a sag that recovered
    sup.check(_obs(1.3, battery=3.0))
    (tr,) = sup.check(_obs(1.61, battery=3.0))
    assert tr.land_mode is LandMode.NMPC and "battery 3.00 V below 3.10 V" in tr.reason


def test_link_loss_and_second_ctrl_c_stop_at_once() -> None:
    sup = _flying()
    (tr,) = sup.check(_obs(1.0, link_lost="radio gone"))
    assert tr.target is Phase.STOPPED and "link lost: radio gone" in tr.reason
    sup = _flying()
    sup.check(_obs(1.0, interrupts=1))
    (tr,) = sup.check(_obs(1.1, interrupts=2))
    assert tr.target is Phase.STOPPED and "second Ctrl-C" in tr.reason
    assert sup.check(_obs(1.2)) == []  # stopped is final


def test_landings_only_escalate_and_keep_their_timeout() -> None:
    sup = _flying()
    sup.land(1.0, LandMode.SAFE, "geofence")
    assert sup.land(1.5, LandMode.NMPC, "battery") is None and sup.land_mode is LandMode.SAFE
    tr = sup.land(2.0, LandMode.BLIND, "stale")
    assert tr is not None and sup.land_mode is LandMode.BLIND and sup.phase_since == 1.0
    sup.check(_obs(2.5, state_age=1.0))
    assert sup.phase is Phase.LAND
    (tr,) = sup.check(_obs(3.01, state_age=2.0))
    assert tr.target is Phase.STOPPED and "blind descent" in tr.reason


def test_landing_and_takeoff_timeouts() -> None:
    sup = _supervisor()
    sup.start(0.0)
    (tr,) = sup.check(_obs(8.1, dev=0.5))
    assert tr.target is Phase.LAND and "take-off timed out" in tr.reason
    (tr,) = sup.check(_obs(18.2, p=(0.0, 0.0, 0.3)))
    assert tr.target is Phase.STOPPED and "landing timed out" in tr.reason


def test_input_fallback_chain_previous_plan_then_hover_then_land() -> None:
    sup = _flying()
    assert sup.choose_input(1.0, True, "", 0.0) is InputMode.SOLUTION
    assert sup.choose_input(1.05, False, "solver failure: Infeasible", 0.05) is InputMode.PREVIOUS_PLAN
    assert sup.choose_input(1.5, False, "solver failure: Infeasible", 0.5) is InputMode.PREVIOUS_PLAN
    assert sup.choose_input(1.55, False, "solver failure: Infeasible", 0.55) is InputMode.HOVER
    assert sup.choose_input(2.5, False, "solver failure: Infeasible", 1.5) is InputMode.HOVER
    assert sup.phase is Phase.TRACK
    assert sup.choose_input(2.55, False, "solver failure: Infeasible", 1.55) is InputMode.SAFE_LAND
    assert sup.phase is Phase.LAND and sup.land_mode is LandMode.SAFE
    assert "no usable NMPC plan for 1.55 s (solver failure: Infeasible)" in sup.transitions[-1].reason
    assert [e.mode for e in sup.events] == [InputMode.PREVIOUS_PLAN, InputMode.HOVER, InputMode.SAFE_LAND]


def test_late_plans_keep_the_nmpc_flying() -> None:
    sup = _flying()
    for k in range(100):  # every solve late, each plan 0.1 s old when used
        assert sup.choose_input(1.0 + 0.05 * k, False, "late", 0.1) is InputMode.PREVIOUS_PLAN
    assert sup.phase is Phase.TRACK


def test_without_a_plan_the_chain_counts_from_the_first_fault() -> None:
    sup = _flying()
    assert sup.choose_input(1.0, False, "missed", None) is InputMode.HOVER
    assert sup.choose_input(2.5, False, "missed", None) is InputMode.HOVER
    assert sup.choose_input(2.51, False, "missed", None) is InputMode.SAFE_LAND


def test_bad_supervisor_configs() -> None:
    with pytest.raises(ConfigError, match="geofence"):
        Geofence((0.0, 0.0, 0.0), (1.0, -1.0, 1.0))
    with pytest.raises(ConfigError, match="stale_after"):
        SupervisorConfig(stale_after=0.0)
    with pytest.raises(ConfigError, match=r"tol = 0\.0 m must be a positive"):
        Supervisor(CFG, FENCE, 0.0)
    with pytest.raises(ConfigError, match="no transition"):
        _supervisor()._go(0.0, Phase.HOLD, "skip")
    assert _supervisor().land(0.0, LandMode.SAFE, "Ctrl-C").target is Phase.STOPPED  # nothing to land


def test_one_supervisor_configuration_for_flights_and_calibrations() -> None:
    assert FlightOptions().supervisor == CalibrationOptions().supervisor == SupervisorConfig()
    assert SupervisorConfig().task_timeout == 15.0  # the value flights flew with (the copies said 15 and 20)
    assert FENCE == Geofence((-1.3, -1.3, -0.3), (1.3, 1.3, 1.3))
    # the calibration's box and the margin give the calibration's geofence
    cal = CalibrationOptions()
    assert Geofence.from_box(cal.box_min, cal.box_max, cal.supervisor.geofence_margin) == Geofence(
        (-1.5, -1.5, -0.3), (1.5, 1.5, 1.5)
    )


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda: FlightOptions(rate_hz=0.5), "flight.rate_hz = 0.5 must be in 1..500 Hz"),
        (lambda: FlightOptions(box_projection=1.5), "flight.box_projection = 1.5 must be a fraction in (0, 1]"),
        (lambda: FlightOptions(thrust_preset="fw_1999"), "flight.thrust_preset = 'fw_1999' is unknown; allowed:"),
        (lambda: FlightOptions(supervisor={"hold_time": 1.0}), "flight.supervisor = "),
        (lambda: SupervisorConfig(task_timeout=-1.0), "supervisor.task_timeout = -1.0 must be a positive"),
        (lambda: SupervisorConfig(geofence_margin=math.nan), "supervisor.geofence_margin = nan must be a finite"),
        (lambda: CalibrationOptions(guess_preset="calibrated"), "calibration.guess_preset = 'calibrated' must be"),
        (lambda: CalibrationOptions(height=0.0), "calibration.height = 0.0 must be a positive"),
        (lambda: CalibrationOptions(box_min=(0.0, 0.0)), "calibration.box_min = (0.0, 0.0) must be 3 finite"),
        (lambda: CalibrationOptions(box_max=(1.0, -2.0, 1.0)), "calibration.box_min = (-1.2, -1.2, 0.0) must be"),
        (lambda: FlightOptions(delay_compensation=1), "flight.delay_compensation = 1 must be true or false"),
        (lambda: AdaptationOptions(bounds=(0.5,)), "adaptation.bounds = (0.5,) must be 2 finite numbers"),
    ],
)
def test_option_errors_name_the_field_the_value_and_what_is_allowed(make: object, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        make()  # type: ignore[operator]
    assert words in str(info.value)


# ---- thrust correction and hover controller ----------------------------------------------------------


def _vertical_flight(rho: float, seconds: float, adapt: ThrustAdaptation) -> list[float]:
    """A point mass whose real thrust is rho times the commanded, held at 0.5 m by a PD on the model."""
    m, g, dt = 0.033, 9.81, 0.02
    z, vz, history = 0.5, 0.0, []
    for k in range(round(seconds / dt)):
        force_model = m * (g + 4.0 * (0.5 - z) - 3.0 * vz)
        commanded = adapt.correction * force_model
        c = adapt.update(k * dt, z, vz, 1.0, commanded)
        history.append(c)
        vz += (rho * commanded / m - g) * dt
        z += vz * dt
    return history


@pytest.mark.parametrize("rho", [1.0 / 1.15, 1.2 / 1.15, 0.8])
def test_thrust_correction_converges_to_the_inverse_error(rho: float) -> None:
    adapt = ThrustAdaptation(0.033, options=AdaptationOptions(lag_s=0.0))
    history = _vertical_flight(rho, 6.0, adapt)
    assert history[-1] == pytest.approx(1.0 / rho, rel=0.01)
    assert adapt.estimate == pytest.approx(1.0 / rho, rel=0.01)


def test_thrust_correction_is_bounded_frozen_on_the_ground_and_reset() -> None:
    adapt = ThrustAdaptation(0.033, options=AdaptationOptions(bounds=(0.95, 1.05)))
    _vertical_flight(0.9, 4.0, adapt)
    assert adapt.correction == pytest.approx(1.05, abs=1e-3) and adapt.estimate == 1.05  # 1 / 0.9 clipped
    adapt.reset()
    assert adapt.correction == 1.0 and adapt.estimate is None
    for k in range(200):  # on the ground: nothing moves whatever the force
        adapt.update(0.02 * k, 0.0, 0.0, 1.0, 0.2)
    assert adapt.correction == 1.0
    with pytest.raises(ConfigError, match="bounds"):
        AdaptationOptions(bounds=(1.1, 1.5))


def test_hover_controller_signs() -> None:
    hc = HoverController(0.033)
    x = hover_state((0.0, 0.0, 0.5))
    cmd = hc.update(x, np.array([0.3, 0.0, 0.5]), 0.02)
    assert cmd.pitch > 0 and abs(cmd.roll) < 1e-12  # target ahead (+x): nose down
    cmd = hc.update(x, np.array([0.0, 0.3, 0.5]), 0.02)
    assert cmd.roll < 0  # target left (+y): left side down, negative roll
    x[3:7] = euler_to_quat(0.0, 0.0, math.pi / 2)  # facing +y: +x in the world is to the right
    cmd = hc.update(x, np.array([0.3, 0.0, 0.5]), 0.02)
    assert cmd.roll > 0 and abs(cmd.pitch) < 1e-9
    cmd = hc.update(hover_state((0.0, 0.0, 0.4)), np.array([0.0, 0.0, 0.5]), 0.02)
    assert cmd.total_force > 0.033 * 9.81


# ---- decoding the log -------------------------------------------------------------------------------


def test_state_from_log_converts_units_frames_and_the_legacy_pitch_rate() -> None:
    from cflib.utils.encoding import compress_quaternion

    q = euler_to_quat(0.1, -0.2, 1.0)
    v_world = np.array([0.3, -0.2, 0.1])
    w = np.array([0.05, 0.2, -0.3])
    data = {
        "stateEstimateZ.x": 100,
        "stateEstimateZ.y": -200,
        "stateEstimateZ.z": 500,
        "stateEstimateZ.vx": 300,
        "stateEstimateZ.vy": -200,
        "stateEstimateZ.vz": 100,
        "stateEstimateZ.quat": int(compress_quaternion(np.r_[q[1:], q[0]])),
        "stateEstimateZ.rateRoll": 50,
        "stateEstimateZ.ratePitch": -200,
        "stateEstimateZ.rateYaw": -300,
    }
    x = state_from_log(data)
    assert x[:3] == pytest.approx([0.1, -0.2, 0.5])
    assert x[3:7] == pytest.approx(q, abs=2e-3)
    assert rotation(x[3:7]) @ x[7:10] == pytest.approx(v_world, abs=2e-3)  # body velocity
    assert x[10:13] == pytest.approx(w)
    assert rotation(q) == pytest.approx(rotation_matrix(q))
    assert np.isnan(decode_quaternion(0x3FFFFFFF)).all()  # a corrupt sample decodes to NaN


# ---- the flight log ---------------------------------------------------------------------------------


def test_log_lines_are_strict_json_and_a_truncated_last_line_is_tolerated(tmp_path: object) -> None:
    path = tmp_path / "flight.jsonl"  # type: ignore[operator]
    with FlightLogWriter(path, fsync_every=2) as w:
        w.write({"type": "header", "uri": "x"})
        for k in range(5):
            w.write({"type": "cycle", "k": k, "x": np.array([1.0, math.nan]), "phase": Phase.TRACK})
        w.write({"type": "summary", "ok": True}, sync=True)
    log = read_flight_log(path)
    assert log.header == {"type": "header", "uri": "x"} and len(log.cycles) == 5 and log.summary is not None
    assert log.cycles[0]["x"] == [1.0, None] and log.cycles[0]["phase"] == "track" and not log.truncated
    for line in path.read_text().splitlines():
        json.loads(line)
    text = path.read_text()
    path.write_text(text + '{"type": "cycle", "k": 5, "x": [1.0')  # a crash while writing a line
    log = read_flight_log(path)
    assert len(log.cycles) == 5 and log.truncated
    path.write_text(text.replace('"k":2', '"k":2,,', 1))
    with pytest.raises(ConfigError, match="line 4"):
        read_flight_log(path)


# ---- vehicle profiles -------------------------------------------------------------------------------


def test_profile_round_trip_and_lookup(tmp_path: object) -> None:
    assert profile_name("udp://127.0.0.1:19850") == "udp-127.0.0.1-19850"
    assert profile_name("radio://0/80/2M/E7E7E7E7E7") == "radio-0-80-2M-E7E7E7E7E7"
    prof = VehicleProfile(
        name="udp-127.0.0.1-19850",
        uri="udp://127.0.0.1:19850",
        hover_command=42360.5,
        samples=80,
        model_mass=0.033,
        calibrated_utc="2026-01-01T00:00:00+00:00",
    )
    path = prof.save(tmp_path)
    assert path.name == "udp-127.0.0.1-19850.toml"
    assert VehicleProfile.load(path) == prof
    assert find_profile("udp://127.0.0.1:19850", folder=tmp_path) == prof
    assert find_profile("udp://127.0.0.1:19851", folder=tmp_path) is None
    assert find_profile(profile="udp-127.0.0.1-19850", folder=tmp_path) == prof
    assert find_profile(profile=path) == prof
    with pytest.raises(ConfigError, match="calibrate"):
        find_profile("udp://127.0.0.1:19851", folder=tmp_path, required=True)
    with pytest.raises(ConfigError, match="no vehicle profile named"):
        find_profile(profile="other", folder=tmp_path)
    path.write_text(path.read_text().replace("42360.5", "70000.0"))
    with pytest.raises(ConfigError, match="hover_command"):
        VehicleProfile.load(path)
