"""End to end through the REAL cflib 0.1.34 client: the virtual Crazyflie serves in a child process on a
free UDP port, the flight loop connects with cflib, logs stateEstimateZ at 100 Hz and sends setpoints.

The controller is the real-time iteration backend (``rti``; condensed collocation for dc), fast
enough for both to fly at 50 Hz (multiple shooting's set-point flight is the control flight of
test_fuzz_flight.py, checked the same way): the plan is re-solved from the latest state every period. (IPOPT
keeps only lower rates and overruns under load.) Every test here is marked ``realtime``.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from crazympc.config import load_config
from crazympc.crazyflie.calibration import calibrate, find_profile
from crazympc.crazyflie.commands import fly_command, report_flight_command
from crazympc.crazyflie.flight import FlightOptions, FlightResult, fly
from crazympc.crazyflie.flightlog import read_flight_log, report_flight
from crazympc.crazyflie.simlink import VirtualCrazyflieProcess
from crazympc.crazyflie.supervisor import Phase
from crazympc.setpoint import ThrustMap
from crazympc.virtual_cf.vehicle import VehicleConfig

RATE_HZ = {"dms": 50.0, "dc": 50.0}
RTI = ["solver.backend=rti"]
RTI_DC = ["solver.backend=rti", "transcription.condensed=true"]
TARGET = (-0.5, 0.5, 0.5)

pytestmark = pytest.mark.realtime  # every test here flies the virtual Crazyflie in real time


def check_log(path: Path, res: FlightResult | None = None) -> None:
    log = read_flight_log(path)
    assert not log.truncated and log.header is not None and log.summary is not None
    for line in path.read_text().splitlines():
        json.loads(line)
    if res is not None:
        assert len(log.cycles) == res.cycles
        assert [tr["reason"] for tr in log.transitions()] == [tr.reason for tr in res.transitions]


def _check_landed_at_rest(snap: dict) -> None:
    assert snap["on_ground"] and snap["state"][2] == 0.0
    assert not any(snap["motor_commands"]) and snap["rejected"] == 0 and snap["errors"] == 0


@pytest.mark.timeout(150)
def test_dc_flies_the_setpoint_task_through_the_command_function(
    tmp_path: Path, capsys: pytest.CaptureFixture, flight_cache: Path
) -> None:
    with VirtualCrazyflieProcess(VehicleConfig()) as vcf:
        code = fly_command(
            vcf.uri,
            method="dc",
            task="setpoint",
            preset="fair",
            overrides=RTI_DC,
            rate_hz=RATE_HZ["dc"],
            log_dir=tmp_path,
            profile_dir=tmp_path / "profiles",
            cache_dir=flight_cache,
        )
        snap = vcf.snapshot()
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    (log_path,) = tmp_path.glob("*_dc_setpoint.jsonl")
    check_log(log_path)
    summary = read_flight_log(log_path).summary
    assert summary["succeeded"] and summary["deviation_at_land"] <= 0.05 and summary["method"] == "dc"
    _check_landed_at_rest(snap)
    assert report_flight_command(log_path, tmp_path / "report") == 0
    assert sorted(p.name for p in (tmp_path / "report").glob("*.png")) == [
        "adaptation.png",
        "deviation.png",
        "setpoints.png",
        "solve_times.png",
        "trajectory.png",
    ]


#: The judged bound on the figure-8's tracking RMSE over its second period through cflib, m.
FIGURE8_RMSE_BOUND = 0.02


def _check_figure8(res: FlightResult, snap: dict) -> None:
    """Two periods tracked (the second fully measured), held at the end point, landed; RMSE below 2 cm."""
    reasons = [tr.reason for tr in res.transitions]
    assert res.succeeded and res.exit_code == 0, reasons
    assert res.path == "figure8" and res.tracked and res.held and res.landed, reasons
    assert [tr.target for tr in res.transitions][2:4] == [Phase.PATH, Phase.TRACK], reasons
    assert res.tracking_samples >= 0.9 * 8.0 * 50.0  # the second period's cycles at 50 Hz
    assert res.tracking_rmse_m < FIGURE8_RMSE_BOUND, (res.tracking_rmse_m, res.tracking_max_error_m)
    assert abs(snap["state"][0]) < 0.1 and abs(snap["state"][1]) < 0.1  # landed below the end point (0, 0)
    _check_landed_at_rest(snap)
    check_log(res.log_path, res)
    summary = read_flight_log(res.log_path).summary
    assert summary["tracking_rmse_m"] == res.tracking_rmse_m and summary["succeeded"]


@pytest.mark.timeout(240)
def test_figure8_on_a_heavier_vehicle_with_another_thrust_map_after_calibration(
    tmp_path: Path, flight_cache: Path
) -> None:
    """The default preset's figure-8 through cflib at 50 Hz, within 2 cm, on a vehicle 15 % heavier with a
    thrust map 20 % stronger than fw_2025_09 assumes, after calibrating it (the other direction, 20 %
    weaker, cannot hover at all: it would need a command of 63,600, above the firmware's 60,000); the
    flight's report. (The nominal vehicle's figure-8 is this flight without the mismatch: its checks
    are these, on the harder vehicle.)"""
    vehicle = VehicleConfig(mass=0.033 * 1.15, thrust_max=0.12 * 1.2)
    true_hover = ThrustMap(thrust_max=0.144).hover_command_for(0.033 * 1.15)  # 42,360
    profiles = tmp_path / "profiles"
    with VirtualCrazyflieProcess(vehicle) as vcf:
        cal = calibrate(vcf.uri, profile_dir=profiles, log_path=tmp_path / "calibration.jsonl", cache_dir=flight_cache)
        assert cal.path == profiles / f"udp-127.0.0.1-{vcf.port}.toml"
        assert cal.profile.hover_command == pytest.approx(true_hover, rel=0.02)
        assert cal.guess_command == pytest.approx(44200, rel=0.01)  # what fw_2025_09 predicts for 33 g
        profile = find_profile(vcf.uri, folder=profiles)
        assert profile == cal.profile
        time.sleep(0.5)
        res = fly(
            vcf.uri,
            load_config("dms", "figure8", "default"),
            FlightOptions(rate_hz=50.0),
            profile=profile,
            log_path=tmp_path / "heavy_figure8.jsonl",
            cache_dir=flight_cache,
        )
        snap = vcf.snapshot()
    assert res.thrust_map.startswith("calibrated")
    assert res.thrust_correction == pytest.approx(1.0, abs=0.05)  # the calibration left little to correct
    _check_figure8(res, snap)
    check_log(tmp_path / "calibration.jsonl")
    assert "tracking.png" in [p.name for p in report_flight(res.log_path, tmp_path / "report")]


@pytest.mark.timeout(120)
def test_link_loss_when_the_server_dies_mid_flight(tmp_path: Path, flight_cache: Path) -> None:
    cfg = load_config("dms", "setpoint", "fair", overrides=RTI)
    log_path = tmp_path / "lost.jsonl"
    killed: dict[str, float] = {}
    vcf = VirtualCrazyflieProcess(VehicleConfig()).start()

    def kill_when_tracking() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if log_path.exists() and '"phase":"track"' in log_path.read_text():
                vcf.kill()
                killed["t"] = time.monotonic()
                return
            time.sleep(0.02)

    watcher = threading.Thread(target=kill_when_tracking, daemon=True)
    watcher.start()
    options = FlightOptions(rate_hz=RATE_HZ["dms"])
    try:
        res = fly(vcf.uri, cfg, options, log_path=log_path, cache_dir=flight_cache)
    finally:
        vcf.stop()
    assert "t" in killed
    assert res.phase is Phase.STOPPED and not res.succeeded
    reasons = " | ".join(tr.reason for tr in res.transitions)
    assert res.link_lost or "stale" in reasons, reasons
    # it stopped at once (link lost) or after the blind descent, counted in periods, not wall time:
    # no more than blind_land_time of periods in the landing, and nothing else ended the flight
    assert res.link_lost or ("stale" in reasons and "blind descent" in (res.stop_reason or "")), reasons
    landing = [c for c in read_flight_log(log_path).cycles if c["phase"] == "land"]
    assert len(landing) <= options.supervisor.blind_land_time * options.rate_hz + 2
    assert res.exit_code in (1, 2)
    check_log(log_path, res)
