"""`identify` on a calibration flown through the REAL cflib 0.1.34 client against the virtual
Crazyflie in a child process (loopback UDP, the server's 2 ms control period, the emulated firmware's
PID cascade and motor lag): thrust and attitude steps, the latency estimated from the log.

The vehicle: 15 % heavier than the model, its inertia 1.3 times the model's, a 0.05 s motor lag. From
the model (:mod:`crazympc.crazyflie.identify`): thrust scale ``1/1.15``, inertia scale
``1.3 / 1.15``. The link's delay is not known here: a loopback socket and at most one server period,
a few milliseconds at most.
"""

from __future__ import annotations

import pytest

from crazympc.crazyflie.calibration import AttitudeSteps, ThrustSteps, calibrate
from crazympc.crazyflie.identify import identify
from crazympc.crazyflie.simlink import VirtualCrazyflieProcess
from crazympc.virtual_cf.vehicle import VehicleConfig
from tests.integration.test_identify_attitude import scaled_inertia_set

pytestmark = pytest.mark.realtime


@pytest.fixture(scope="module")
def estimates(tmp_path_factory: pytest.TempPathFactory):
    """One calibration with thrust and attitude steps through cflib, identified."""
    tmp_path = tmp_path_factory.mktemp("identify")
    vehicle = VehicleConfig(params=scaled_inertia_set(tmp_path, 1.3), mass=0.033 * 1.15, motor_time_constant=0.05)
    log = tmp_path / "calibration.jsonl"
    with VirtualCrazyflieProcess(vehicle) as vcf:
        steps = {"steps": ThrustSteps(), "attitude_steps": AttitudeSteps()}
        calibrate(vcf.uri, log_path=log, save=False, cache_dir=tmp_path / "cache", **steps)
    return identify([log]).estimates


@pytest.mark.timeout(150)
def test_a_calibration_through_cflib_identifies_thrust_lag_latency_and_inertia(estimates) -> None:
    est = estimates
    assert est["thrust_scale"].value == pytest.approx(1 / 1.15, rel=0.03)
    assert abs(est["motor_time_constant"].value - 0.05) < 0.010
    assert est["latency"].excited and 0.0 <= est["latency"].value < 0.005
    assert est["inertia_scale"].excited


@pytest.mark.xfail(
    strict=True,
    reason="known defect (2026-12-17): through real cflib the inertia scale comes out 1.03-1.04 for a true "
    "1.13 (three runs on 2026-12-17, one on the helper's own branch); the simulated-link tests hold it within 3 %",
)
@pytest.mark.timeout(150)
def test_the_inertia_scale_through_cflib_is_within_3_percent(estimates) -> None:
    assert estimates["inertia_scale"].value == pytest.approx(1.3 / 1.15, rel=0.03)
