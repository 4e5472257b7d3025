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
def estimates(tmp_path_factory: pytest.TempPathFactory, flight_cache):
    """One calibration with thrust and attitude steps through cflib, identified."""
    tmp_path = tmp_path_factory.mktemp("identify")
    vehicle = VehicleConfig(params=scaled_inertia_set(tmp_path, 1.3), mass=0.033 * 1.15, motor_time_constant=0.05)
    log = tmp_path / "calibration.jsonl"
    with VirtualCrazyflieProcess(vehicle) as vcf:
        steps = {"steps": ThrustSteps(), "attitude_steps": AttitudeSteps()}
        calibrate(vcf.uri, log_path=log, save=False, cache_dir=flight_cache, **steps)
    return identify([log]).estimates


@pytest.mark.timeout(150)
def test_a_calibration_through_cflib_identifies_thrust_lag_latency_and_inertia(estimates) -> None:
    est = estimates
    assert est["thrust_scale"].value == pytest.approx(1 / 1.15, rel=0.03)
    assert abs(est["motor_time_constant"].value - 0.05) < 0.010
    assert est["latency"].excited and 0.0 <= est["latency"].value < 0.005
    assert est["inertia_scale"].excited


#: Through the real-time link the inertia scale lands 2-6 % above the truth (three calibrations,
#: docs/data/identify-cflib/: 1.175, 1.192, 1.157 for 1.130, the windows timed at -0.6 to -1.5 ms),
#: where the simulated link, stepped in lock with the firmware, holds it within 3 %
#: (tests/integration/test_identify_attitude.py): the bound here is that spread's, not the 3 % one.
INERTIA_REL_THROUGH_CFLIB = 0.07


@pytest.mark.timeout(150)
def test_the_inertia_scale_through_cflib_is_found_with_the_timing_of_the_steps(estimates) -> None:
    assert estimates["inertia_scale"].value == pytest.approx(1.3 / 1.15, rel=INERTIA_REL_THROUGH_CFLIB)
