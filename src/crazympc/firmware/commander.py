"""The commander: what a setpoint packet becomes inside the firmware (``setpoint_t``).

``crtp_commander_rpyt.c``: thrust lock until one setpoint with thrust 0, thrust below 1000 is 0,
above 60000 is 60000; roll/pitch are angles (or rates, ``flightmode.stabModeRoll/Pitch = 0``); the
yaw rate is *inverted* (``attitudeRate.yaw = -values->yaw``, "legacy rate input is inverted"), or
taken as an absolute yaw with ``flightmode.stabModeYaw = 1``. Pitch arrives in the legacy sign
because cflib negates it on the wire. ``crtp_commander_generic.c``: the position and stop setpoints.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum

from crazympc.errors import ConfigError
from crazympc.firmware.params import STAB_MODE_RATE
from crazympc.setpoint import THRUST_COMMAND_MAX, THRUST_COMMAND_MIN


class AxisMode(IntEnum):
    """Setpoint axis modes (``stabilizer_types.h`` stab_mode_t)."""

    DISABLE = 0
    ABS = 1
    VELOCITY = 2


@dataclass
class FirmwareSetpoint:
    """The subset of the firmware's ``setpoint_t`` an rpyt, position or stop setpoint fills.

    Not the setpoint the ground station sends (:class:`crazympc.setpoint.RpytSetpoint`): this is
    what the commander made of it, in the firmware's units and signs.

    Attributes:
        thrust: Base thrust command (already locked/clamped by the decoder).
        roll, pitch, yaw: Attitude, deg; pitch in the legacy sign.
        roll_rate, pitch_rate, yaw_rate: deg/s; pitch in the legacy sign.
        mode_roll, mode_pitch, mode_yaw: :class:`AxisMode` of each axis.
        mode_x, mode_y, mode_z: :class:`AxisMode` of the position axes (ABS for position setpoints).
        position: Position setpoint (x, y, z), m, world frame.
        timestamp: Firmware time at which the commander accepted it, s.
    """

    thrust: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0
    yaw_rate: float = 0.0
    mode_roll: AxisMode = AxisMode.DISABLE
    mode_pitch: AxisMode = AxisMode.DISABLE
    mode_yaw: AxisMode = AxisMode.DISABLE
    mode_x: AxisMode = AxisMode.DISABLE
    mode_y: AxisMode = AxisMode.DISABLE
    mode_z: AxisMode = AxisMode.DISABLE
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    timestamp: float = 0.0

    def copy(self) -> FirmwareSetpoint:
        """A copy."""
        return FirmwareSetpoint(**self.__dict__)

    @property
    def modes(self) -> tuple[int, int, int, int, int, int]:
        """The setpoint mode (x, y, z, roll, pitch, yaw) that ``setpointModeChanged`` compares."""
        return (
            int(self.mode_x),
            int(self.mode_y),
            int(self.mode_z),
            int(self.mode_roll),
            int(self.mode_pitch),
            int(self.mode_yaw),
        )

    @property
    def uses_position(self) -> bool:
        """Whether any position axis is controlled (the position controller's outputs are used)."""
        return any(m is not AxisMode.DISABLE for m in (self.mode_x, self.mode_y, self.mode_z))


@dataclass
class FirmwareStats:
    """Counts of setpoints the firmware accepted or ignored."""

    rpyt_setpoints: int = 0
    stop_setpoints: int = 0
    notify_stops: int = 0
    ignored_while_locked: int = 0


def base_thrust(thrust: int, thrust_locked: bool) -> float:
    """The base thrust of an rpyt setpoint: 0 while locked or below 1000, at most 60000."""
    if thrust_locked or thrust < THRUST_COMMAND_MIN:
        return 0.0
    return float(min(thrust, THRUST_COMMAND_MAX))


def rpyt_setpoint(
    roll: float, pitch_wire: float, yawrate_wire: float, thrust: float, params: Mapping[str, float | int]
) -> FirmwareSetpoint:
    """``crtp_commander_rpyt.c``'s decoding of the values as on the wire, by the flight-mode parameters.

    Args:
        roll: deg.
        pitch_wire: deg, legacy sign (cflib sends ``-pitch``).
        yawrate_wire: deg/s as sent; inverted in rate mode, or an absolute yaw in deg in angle mode.
        thrust: The base thrust (:func:`base_thrust`).
        params: The firmware's parameters (``flightmode.stabMode*``).
    """
    sp = FirmwareSetpoint(thrust=thrust)
    if params["flightmode.stabModeRoll"] == STAB_MODE_RATE:
        sp.mode_roll, sp.roll_rate = AxisMode.VELOCITY, roll
    else:
        sp.mode_roll, sp.roll = AxisMode.ABS, roll
    if params["flightmode.stabModePitch"] == STAB_MODE_RATE:
        sp.mode_pitch, sp.pitch_rate = AxisMode.VELOCITY, pitch_wire
    else:
        sp.mode_pitch, sp.pitch = AxisMode.ABS, pitch_wire
    if params["flightmode.stabModeYaw"] == STAB_MODE_RATE:
        sp.mode_yaw, sp.yaw_rate = AxisMode.VELOCITY, -yawrate_wire  # "legacy rate input is inverted"
    else:
        sp.mode_yaw, sp.yaw = AxisMode.ABS, yawrate_wire
    return sp


def position_setpoint(x: float, y: float, z: float, yaw_deg: float) -> FirmwareSetpoint:
    """``positionDecoder``: position (m, world) and yaw (deg, absolute) controlled.

    Raises:
        ConfigError: a non-finite value.
    """
    values = (x, y, z, yaw_deg)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
        raise ConfigError(f"position setpoint (x, y, z, yaw_deg) must be finite numbers, got {values!r}")
    return FirmwareSetpoint(
        mode_x=AxisMode.ABS,
        mode_y=AxisMode.ABS,
        mode_z=AxisMode.ABS,
        position=(float(x), float(y), float(z)),
        mode_yaw=AxisMode.ABS,
        yaw=float(yaw_deg),
    )
