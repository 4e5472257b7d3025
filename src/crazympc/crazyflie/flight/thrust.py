"""The flight's thrust map, and the OCP's motor-speed bound lowered to what that map can deliver."""

from __future__ import annotations

import dataclasses
import math

from crazympc.config import RunConfig
from crazympc.crazyflie.calibration import VehicleProfile
from crazympc.dynamics import Dynamics
from crazympc.errors import ConfigError
from crazympc.setpoint import ThrustMap, ThrustMapPreset


def resolve_thrust_map(dynamics: Dynamics, preset: ThrustMapPreset | None, profile: VehicleProfile | None) -> ThrustMap:
    """The thrust map of a flight: a profile's ``calibrated`` map unless a firmware preset is asked for.

    Raises:
        ConfigError: ``calibrated`` asked for without a profile.
    """
    if preset is None:
        preset = ThrustMapPreset.CALIBRATED if profile is not None else ThrustMapPreset.FW_2025_09
    if preset is ThrustMapPreset.CALIBRATED:
        if profile is None:
            raise ConfigError("thrust map 'calibrated' needs a vehicle profile: run `crazympc calibrate URI` first")
        return ThrustMap.calibrated(profile.hover_command, dynamics.params.mass, dynamics.params.gravity)
    return ThrustMap(preset)


def reachable_input(dynamics: Dynamics, thrust_map: ThrustMap, headroom: float = 1.0) -> float:
    """The per-motor input (krpm or N) at which four motors give ``thrust_map.max_force / headroom``."""
    per_motor = thrust_map.max_force / headroom / 4.0
    if dynamics.input_model.value == "motor_speed_krpm":
        return math.sqrt(per_motor / dynamics.params.thrust_coefficient)
    return per_motor


def flight_config(cfg: RunConfig, dynamics: Dynamics, thrust_map: ThrustMap, headroom: float) -> RunConfig:
    """``cfg`` with ``ocp.u_max`` lowered to what the thrust map can deliver (unchanged if already lower).

    Raises:
        ConfigError: the reachable input does not exceed the hover input (the vehicle cannot climb).
    """
    if not (isinstance(headroom, (int, float)) and math.isfinite(headroom) and headroom >= 1.0):
        raise ConfigError(f"flight thrust_headroom = {headroom!r} must be a number >= 1")
    reach = reachable_input(dynamics, thrust_map, headroom)
    configured = float(dynamics.u_max[0]) if cfg.ocp.u_max is None else float(cfg.ocp.u_max)
    if reach >= configured:
        return cfg
    hover = float(dynamics.hover_input()[0])
    if reach <= hover * 1.02:
        raise ConfigError(
            f"thrust map {thrust_map.describe()} reaches at most {thrust_map.max_force:.3f} N: "
            f"not enough to climb with the model's weight "
            f"{dynamics.params.mass * dynamics.params.gravity:.3f} N"
        )
    return dataclasses.replace(cfg, ocp=dataclasses.replace(cfg.ocp, u_max=round(reach, 4)))
