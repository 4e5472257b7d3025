"""The grid flown as a user with a calibrated and identified vehicle flies it.

Before its trial, every vehicle of the grid is calibrated and identified the way a user would do it
on hardware: ``calibrate`` with thrust and attitude steps (:mod:`crazympc.crazyflie.calibration`)
flies it through :class:`~crazympc.crazyflie.plantlink.PlantLink` (the project's plant with the
vehicle's realism options: its motor lag, thrust, mass and inertia scales and the typical drag,
behind the emulated firmware, on a ground; the link delays setpoints and samples by half the grid's
actuation latency each way, the same round trip), and ``identify`` fits the log
(:mod:`crazympc.crazyflie.identify`) into a vehicle profile. The vehicle is the trial's own plant
(``cfg.plant``). The trial then flies the grid's plant
as ``fly`` flies with that profile: the ground station turns forces into thrust commands with the
profile's calibrated map (:func:`crazympc.crazyflie.flight.resolve_thrust_map`), the controller
otherwise the shipped preset's. A vehicle whose calibration fails is flown without a profile (the
``fw_2025_09`` map, what ``fly`` does then), and the record says why.

Two differences from ``fly``, stated here once: ``fly`` also lowers ``ocp.u_max`` to what the map
can deliver (:func:`~crazympc.crazyflie.flight.flight_config`) and corrects the thrust online; the
sweep flies one controller on every vehicle and the offset-free prediction in its place.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crazympc.config import RunConfig
from crazympc.crazyflie.calibration import AttitudeSteps, ThrustSteps, calibrate
from crazympc.crazyflie.flight import resolve_thrust_map
from crazympc.crazyflie.identify import identified_profile, identify
from crazympc.crazyflie.plantlink import PlantCrazyflie, PlantLink
from crazympc.dynamics import Dynamics
from crazympc.errors import CrazyMpcError
from crazympc.params import load_params
from crazympc.setpoint import ThrustMap
from crazympc.sim.realism import PlantRealism

__all__ = ["Identified", "identify_vehicle", "true_parameters"]

#: The identified parameters compared with the vehicle's truth in each record.
COMPARED = ("thrust_scale", "motor_time_constant", "inertia_scale")


@dataclass(frozen=True)
class Identified:
    """What calibrating and identifying one vehicle gave.

    Attributes:
        thrust_map: The ground station's map (``None``: no profile, the calibration failed).
        record: JSON-ready: the hover command, each compared estimate with its deviation and the
            truth, or the calibration's error.
    """

    thrust_map: ThrustMap | None
    record: dict[str, Any]


def true_parameters(realism: PlantRealism) -> dict[str, float]:
    """What ``identify`` should find on a plant with these realism options
    (:mod:`crazympc.crazyflie.identify`): the force per command over the mass and the inertia over
    the mass, relative to the model's, and the motor lag."""
    return {
        "thrust_scale": realism.thrust_scale / realism.mass_scale,
        "motor_time_constant": realism.motor_tau,
        "inertia_scale": realism.inertia_scale / realism.mass_scale,
    }


def identify_vehicle(cfg: RunConfig) -> Identified:
    """Calibrate (thrust and attitude steps) and identify the plant of ``cfg`` (its realism options,
    its actuation latency split into half each way on the link); its profile's thrust map.

    Never raises for a vehicle that cannot be calibrated or identified: its record has the reason.
    """
    plant = cfg.plant.realism()
    truth = true_parameters(plant)
    realism = dataclasses.replace(plant, latency=0.0)  # the link delays instead
    params_set = cfg.plant.set or cfg.params.set
    try:
        with tempfile.TemporaryDirectory(prefix="crazympc-identify-") as tmp:
            log = Path(tmp) / "calibration.jsonl"
            link = PlantLink(PlantCrazyflie(realism, params_set=params_set), latency=0.5 * plant.latency)
            cal = calibrate(
                None,
                link=link,
                params_set=params_set,
                log_path=log,
                save=False,
                steps=ThrustSteps(),
                attitude_steps=AttitudeSteps(),
            )
            result = identify([log])
            profile = identified_profile(result, base=cal.profile)
    except (CrazyMpcError, ValueError, OSError) as exc:
        return Identified(None, {"error": f"{type(exc).__name__}: {exc}"[:300], "truth": truth})
    model = Dynamics(load_params(cfg.params.set))
    record: dict[str, Any] = {"error": None, "hover_command": profile.hover_command, "truth": truth}
    for name in COMPARED:
        e = result.estimates[name]
        record[name] = {"value": e.value, "std": e.std, "excited": e.excited}
    return Identified(resolve_thrust_map(model, None, profile), record)
