"""``crazympc fly`` with the shipped default on Crazyflies it does not know, through real cflib and the
virtual Crazyflie (the emulated firmware's PID cascade, motor lag): corners of the grid of
docs/robustness.md, held to the same criterion over the last second of the hold."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.crazyflie.flight import FlightOptions, fly
from crazympc.crazyflie.flightlog import read_flight_log
from crazympc.crazyflie.simlink import VirtualCrazyflieProcess
from crazympc.dynamics import STATE
from crazympc.experiments.robustness.grid import BODY_RATE_RMS, HEIGHT_OFFSET_M
from crazympc.flight_options import SupervisorConfig
from crazympc.setpoint import FW_2025_09_THRUST_MAX
from crazympc.virtual_cf.vehicle import VehicleConfig

pytestmark = pytest.mark.realtime

MODEL_MASS = 0.033  # kg, the seed_corrected set the default preset's model uses


@pytest.mark.timeout(200)
@pytest.mark.parametrize(
    ("tau", "thrust", "mass"),
    [(0.15, 0.75, 0.85), (0.02, 1.25, 1.15)],
    ids=["slow-weak-light", "fast-strong-heavy"],
)
def test_the_shipped_default_flies_a_vehicle_it_does_not_know(
    tmp_path: Path, flight_cache: Path, tau, thrust, mass
) -> None:
    vehicle = VehicleConfig(mass=MODEL_MASS * mass, thrust_max=FW_2025_09_THRUST_MAX * thrust, motor_time_constant=tau)
    cfg = load_config("dms", "setpoint", "default")  # nothing told about the vehicle
    with VirtualCrazyflieProcess(vehicle) as vcf:
        res = fly(
            vcf.uri,
            cfg,
            FlightOptions(supervisor=SupervisorConfig(hold_time=3.0)),
            log_path=tmp_path / "flight.jsonl",
            cache_dir=flight_cache,
        )
    reasons = [tr.reason for tr in res.transitions]
    assert res.succeeded and res.reached and res.held and res.landed, reasons
    log = read_flight_log(res.log_path)
    hold = [c for c in log.cycles if c["phase"] == "hold" and c.get("x_meas") is not None]
    last = hold[-50:]  # the last second, at fly's 50 Hz
    x = np.array([c["x_meas"] for c in last])
    offset = float(np.mean(x[:, 2] - np.array([c["target"][2] for c in last])))
    rate_rms = float(np.sqrt(np.mean(np.sum(x[:, STATE.w] ** 2, axis=1))))
    assert abs(offset) < HEIGHT_OFFSET_M, offset
    assert rate_rms < BODY_RATE_RMS, rate_rms
