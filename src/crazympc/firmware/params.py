"""The firmware parameters the virtual Crazyflie offers: the TOC table, its defaults and C-type storage.

Writes reach the emulation through :meth:`crazympc.firmware.firmware.Firmware.set_param`; the
default PID gains are the firmware's (``platform_defaults_cf2.h``).

Which writes are refused (:func:`check_param_write`, raising :class:`ParamRejected`): a write to a
read-only parameter (``param_logic.c`` ignores it too, and sends no reply); a non-finite value (the
firmware's ``paramWriteProcess`` copies any bytes; refusing NaN and infinity is the project's
choice: they would poison the PIDs); and a value outside the parameter's :attr:`ParamSpec.allowed`
values: the enumerations the firmware reads the parameter as (``RPYType`` for
``flightmode.stabMode*``), or, for ``stabilizer.controller``, the controllers this emulation runs
(the project's choice: the virtual Crazyflie must not pretend to fly a controller it does not
have). A wire value always fits its C type (the write carries the type's bytes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crazympc.errors import ConfigError
from crazympc.firmware import crtp

#: Flight-mode values (``crtp_commander_rpyt.c`` RPYType): ``flightmode.stabModeRoll/Pitch/Yaw``.
STAB_MODE_RATE = 0
STAB_MODE_ANGLE = 1
_STAB_MODES = (STAB_MODE_RATE, STAB_MODE_ANGLE)
_RPY_TYPE = "crtp_commander_rpyt.c (RPYType: RATE = 0, ANGLE = 1)"


class ParamRejected(ConfigError):
    """A parameter write the virtual Crazyflie refuses: read-only, non-finite or outside the allowed values."""


@dataclass(frozen=True)
class ParamSpec:
    """A firmware parameter the virtual Crazyflie offers.

    Attributes:
        group, name: As in the firmware TOC.
        type_code: Param TOC type (:data:`crtp.PARAM_TYPES`).
        default: Boot value.
        read_only: Read-only in the TOC.
        source: Where the parameter and its default come from.
        allowed: The values a write may set (None: any value of the type).
    """

    group: str
    name: str
    type_code: int
    default: float
    read_only: bool = False
    source: str = ""
    allowed: tuple[int, ...] | None = None

    @property
    def full_name(self) -> str:
        """``group.name``."""
        return f"{self.group}.{self.name}"


#: Default CF2 PID gains (docs/crazyflie.md; firmware ``platform_defaults_cf2.h``).
#: Axis -> (kp, ki, kd, kff, integral limit); angles in deg, rates in deg/s.
DEFAULT_GAINS: dict[str, tuple[float, float, float, float, float]] = {
    "rate_roll": (250.0, 500.0, 2.5, 0.0, 33.3),
    "rate_pitch": (250.0, 500.0, 2.5, 0.0, 33.3),
    "rate_yaw": (120.0, 16.7, 0.0, 0.0, 166.7),
    "att_roll": (6.0, 3.0, 0.0, 0.0, 20.0),
    "att_pitch": (6.0, 3.0, 0.0, 0.0, 20.0),
    "att_yaw": (6.0, 1.0, 0.35, 0.0, 360.0),
}


def _gain_params() -> tuple[ParamSpec, ...]:
    out = []
    for group, prefix in (("pid_attitude", "att"), ("pid_rate", "rate")):
        for axis in ("roll", "pitch", "yaw"):
            kp, ki, kd, kff, _ = DEFAULT_GAINS[f"{prefix}_{axis}"]
            for suffix, value in (("kp", kp), ("ki", ki), ("kd", kd), ("kff", kff)):
                out.append(
                    ParamSpec(group, f"{axis}_{suffix}", crtp.PARAM_FLOAT, value, source="attitude_pid_controller.c")
                )
    return tuple(out)


#: Parameters offered, in TOC order. Writes take effect immediately where emulated.
FIRMWARE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "stabilizer",
        "controller",
        crtp.PARAM_UINT8,
        1,
        source="controller.c (0 = auto-select, which is PID; 1 = PID, the one emulated)",
        allowed=(0, 1),
    ),
    ParamSpec("stabilizer", "estimator", crtp.PARAM_UINT8, 2, source="estimator.c (2 = Kalman; not emulated)"),
    ParamSpec("stabilizer", "stop", crtp.PARAM_UINT8, 0, source="supervisor.c paramEmergencyStop"),
    ParamSpec("flightmode", "stabModeRoll", crtp.PARAM_UINT8, STAB_MODE_ANGLE, source=_RPY_TYPE, allowed=_STAB_MODES),
    ParamSpec("flightmode", "stabModePitch", crtp.PARAM_UINT8, STAB_MODE_ANGLE, source=_RPY_TYPE, allowed=_STAB_MODES),
    ParamSpec("flightmode", "stabModeYaw", crtp.PARAM_UINT8, STAB_MODE_RATE, source=_RPY_TYPE, allowed=_STAB_MODES),
    *_gain_params(),
    ParamSpec("pid_attitude", "yawMaxDelta", crtp.PARAM_FLOAT, 0.0, source="attitude_pid_controller.c YAW_MAX_DELTA"),
    ParamSpec("pm", "lowVoltage", crtp.PARAM_FLOAT, 3.2, source="pm_stm32f4.c DEFAULT_BAT_LOW_VOLTAGE"),
    ParamSpec("pm", "criticalLowVoltage", crtp.PARAM_FLOAT, 3.0, source="pm_stm32f4.c DEFAULT_BAT_CRITICAL_LOW"),
    ParamSpec("firmware", "revision0", crtp.PARAM_UINT32, 0x20260800, read_only=True, source="virtual (version.c)"),
    ParamSpec("firmware", "revision1", crtp.PARAM_UINT16, 0, read_only=True, source="virtual (version.c)"),
    ParamSpec("firmware", "modified", crtp.PARAM_UINT8, 0, read_only=True, source="virtual (version.c)"),
)

#: Parameters by ``group.name``.
PARAM_BY_NAME = {p.full_name: p for p in FIRMWARE_PARAMS}


def coerce_param_value(spec: ParamSpec, value: float) -> float | int:
    """``value`` converted to the parameter's C type as the firmware stores it.

    Integers are truncated toward zero and wrapped to the type's width (a C assignment); floats
    are rounded to float32.

    Raises:
        ParamRejected: a non-finite value for an integer parameter.
    """
    vtype = crtp.PARAM_TYPES[spec.type_code]
    if vtype.is_float:
        return float(np.float32(value))
    if not math.isfinite(float(value)):
        raise ParamRejected(f"parameter {spec.full_name} is an integer; got {value!r}")
    packed = crtp.pack_value(vtype, value)
    return crtp.unpack_value(vtype, packed)


def check_param_write(spec: ParamSpec, value: float) -> float | int:
    """The value a write of ``value`` stores, or why the firmware refuses it (module docstring).

    Raises:
        ParamRejected: read-only parameter, non-finite value, or a value outside ``spec.allowed``.
    """
    if spec.read_only:
        raise ParamRejected(f"parameter {spec.full_name!r} is read-only")
    stored = coerce_param_value(spec, value)
    if not math.isfinite(stored):
        raise ParamRejected(f"parameter {spec.full_name!r} must be finite, got {value!r}")
    if spec.allowed is not None and stored not in spec.allowed:
        raise ParamRejected(f"parameter {spec.full_name!r} = {stored!r} is not one of {list(spec.allowed)}")
    return stored
