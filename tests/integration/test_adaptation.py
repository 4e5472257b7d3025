"""Adaptation in flight, made visible: the online thrust correction and the offset-free disturbance
estimate, logged every period and plotted by ``report-flight``.

The flight: the virtual Crazyflie's firmware and physics in simulated time
(:class:`~crazympc.crazyflie.simlink.SimulatedLink`, a 70 ms motor lag, 5 ms link delay each way),
15 % heavier than the model, flown by the ``default`` preset's NMPC at 50 Hz with
``prediction.offset_free`` and the motor lag it has (``prediction.motor_tau = 0.07``), on the
``fw_2025_09`` map (the vehicle's own).

What the mismatch implies, from the model: the vehicle's vertical acceleration per planned force is
``k = m / (1.15 m) = 1/1.15`` of the model's. The thrust correction estimates it from the measured
vertical acceleration against the force sent (:mod:`crazympc.crazyflie.adaptation`) and approaches
``c = 1/k = 1.15``, whatever the disturbance estimate does; once the forces sent are ``1.15`` times
the planned ones the vehicle responds as the model does, so the disturbance estimate (the velocity
the model mispredicts, :mod:`crazympc.estimation`) goes to ``d = 0``. In a steady hover the two hold
the weight together, ``k c (g - d_z) = g``: the thrust scale they imply, ``g / (c (g - d_z))``, is
``1/1.15`` whenever the vehicle hovers, whichever of the two carries the correction.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.crazyflie.flight import FlightOptions, fly
from crazympc.crazyflie.flightlog import read_flight_log, report_flight
from crazympc.crazyflie.simlink import SimulatedLink
from crazympc.flight_options import SupervisorConfig
from crazympc.virtual_cf.vehicle import VehicleConfig

pytestmark = pytest.mark.timeout(240)

HEAVIER = 1.15
G = 9.81


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("adaptation")
    cfg = load_config(
        "dms", "setpoint", "default", overrides=["prediction.offset_free=true", "prediction.motor_tau=0.07"]
    )
    link = SimulatedLink(VehicleConfig(mass=0.033 * HEAVIER), latency=0.005)
    options = FlightOptions(rate_hz=50.0, supervisor=SupervisorConfig(hold_time=4.0))
    res = fly(None, cfg, options, link=link, log_path=folder / "heavier.jsonl")
    assert res.succeeded
    return res.log_path


def test_the_logged_correction_and_disturbance_converge_to_what_the_mismatch_implies(flight: Path) -> None:
    log = read_flight_log(flight)
    head = log.header["adaptation"]
    assert head["offset_free"] and head["thrust_correction"] and head["motor_time_constant"] == 0.07
    hold = [c for c in log.cycles if c["phase"] == "hold"]
    c = np.array([cy["thrust_correction"] for cy in hold])
    d = np.array([cy["disturbance"] for cy in hold])
    assert c[-1] == pytest.approx(HEAVIER, rel=0.01)  # c -> m_vehicle / m_model
    last = slice(-50, None)  # the last second of the hold
    assert np.abs(d[last]).max() < 0.05  # m/s^2: d -> 0 once c carries the correction
    # at every period of the hold the two together hold the weight: g / (c (g - d_z)) = 1/1.15
    implied = G / (c * (G - d[:, 2]))
    assert np.abs(implied * HEAVIER - 1.0).max() < 0.02
    # before the correction moved, the disturbance estimate carried the mismatch: d_z down to about
    # (1/1.15 - 1) g = -1.28 m/s^2 (deeper while the vehicle climbed)
    early = [cy for cy in log.cycles if cy["thrust_correction"] == 1.0 and cy.get("disturbance")]
    assert min(cy["disturbance"][2] for cy in early) < (1 / HEAVIER - 1) * G
    assert all(len(cy["motors_est"]) == 4 for cy in hold)


def test_report_flight_draws_the_adaptation(flight: Path, tmp_path: Path) -> None:
    paths = report_flight(flight, tmp_path / "report")
    assert "adaptation.png" in [p.name for p in paths] and (tmp_path / "report" / "adaptation.png").stat().st_size > 0


def test_an_old_log_without_the_estimates_still_loads_and_plots(flight: Path, tmp_path: Path) -> None:
    old = tmp_path / "old.jsonl"
    lines = []
    for line in flight.read_text().splitlines():
        rec = json.loads(line)
        for key in ("disturbance", "motors_est", "adaptation"):
            rec.pop(key, None)
        lines.append(json.dumps(rec))
    old.write_text("\n".join(lines) + "\n")
    log = read_flight_log(old)
    assert np.isnan(log.column("disturbance")).all() and "adaptation" not in log.header
    assert "adaptation.png" in [p.name for p in report_flight(old, tmp_path / "report")]
