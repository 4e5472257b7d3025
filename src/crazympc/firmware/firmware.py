"""Emulation of the Crazyflie 2.1 firmware behind the radio: pure, stateful, no sockets.

What a legacy rpyt setpoint (``cf.commander.send_setpoint``) goes through on the vehicle, in the
order of the firmware's 1 kHz stabilizer loop, stepped here in 2 ms attitude periods:

1. ``crtp_commander_rpyt.c``: thrust lock until one setpoint with thrust 0, thrust below 1000 is 0,
   above 60000 is 60000; roll/pitch are angles (or rates, ``flightmode.stabModeRoll/Pitch = 0``);
   the yaw rate is *inverted* (``attitudeRate.yaw = -values->yaw``, "legacy rate input is
   inverted"), or taken as an absolute yaw with ``flightmode.stabModeYaw = 1``. Pitch arrives in the
   legacy sign because cflib negates it on the wire.
2. ``supervisor.c`` / ``supervisor_state_machine.c`` at 25 Hz: auto-arming, is-flying detection
   (any motor above idle, 2 s hysteresis), the commander watchdog: a setpoint older than 500 ms
   while flying levels out (roll = pitch = 0, yaw rate 0, thrust kept); older than 2 s while flying
   goes to free fall and then *Locked* (motors off until reboot). ``stabilizer.stop`` does the same.
3. ``controller_pid.c`` + ``attitude_pid_controller.c`` + ``pid.c`` at 500 Hz: the yaw rate is
   integrated into a yaw-angle target, attitude PID -> rate PID (measured-value derivative, yaw
   error wrapped), rate outputs saturated to +/-32767, yaw output negated, everything reset while
   the thrust is 0 or the setpoint mode changes. With position setpoints
   (:meth:`Firmware.handle_position_setpoint`, the generic commander's position packet) a
   pluggable :class:`PositionController` runs at 100 Hz and sets the roll/pitch target and the
   base thrust, as ``positionController`` does inside ``controllerPid``.
4. ``power_distribution_quadrotor.c``: the legacy mixer ``thrust -/+ roll/2 -/+ pitch/2 +/- yaw``
   and the cap (all motors lowered by the excess over 65535, then clamped at 0).
5. The thrust mapping from motor command to rotor force in N (:class:`ThrustMap`, presets of
   crazyflie.md), then a first-order motor lag.

Angles inside the controller are in the firmware's legacy convention: roll and yaw right-handed,
pitch negated (positive = nose up). :meth:`Firmware.step` takes the right-handed attitude and the
body rates (as :mod:`crazympc.dynamics` defines them) and converts.

The position controller itself is not in this module (the PID one is
:class:`crazympc.baselines.pid.PositionPid`); without one, position setpoints are refused.

Not emulated: velocity, althold and poshold setpoints, the high-level commander, tumble
detection, arming requests (CF2.1 auto-arms), the IMU low-pass filters and the PID D-term filters
(the latter off by default in ``attitude_pid_controller.c``), the state estimator (the controller
sees the true state), and battery-voltage effects on thrust (the presets describe
battery-compensated firmware).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum
from typing import Protocol

import numpy as np
from scipy.signal import butter, sosfilt

from crazympc.errors import ConfigError
from crazympc.firmware import crtp

# ---- firmware constants -------------------------------------------------------------------------

#: Attitude and rate PID rate, Hz (crazyflie.md; ``stabilizer_types.h`` ATTITUDE_RATE = RATE_500_HZ).
ATTITUDE_RATE_HZ = 500
#: Control period, s (``controller_pid.c`` ATTITUDE_UPDATE_DT = 1 / ATTITUDE_RATE).
CONTROL_DT = 1.0 / ATTITUDE_RATE_HZ
#: Position-controller rate, Hz (``stabilizer_types.h`` POSITION_RATE = RATE_100_HZ).
POSITION_RATE_HZ = 100
#: Attitude steps per position-controller update (``RATE_DO_EXECUTE(POSITION_RATE, tick)``).
POSITION_EVERY = ATTITUDE_RATE_HZ // POSITION_RATE_HZ
#: Supervisor rate, Hz (``stabilizer_types.h`` RATE_SUPERVISOR = RATE_25_HZ).
SUPERVISOR_RATE_HZ = 25
_SUPERVISOR_EVERY = ATTITUDE_RATE_HZ // SUPERVISOR_RATE_HZ  # control steps per supervisor update

#: Cutoff of the firmware's 2-pole gyro low-pass filter, Hz (``sensors_bmi088_bmp3xx.c``
#: GYRO_LPF_CUTOFF_FREQ = 80, ``lpf2p`` at the 1 kHz IMU rate); optional here (:class:`Firmware`).
GYRO_LPF_CUTOFF_HZ = 80.0

#: Thrust below this is treated as 0 (crazyflie.md; ``crtp_commander_rpyt.c`` MIN_THRUST).
MIN_THRUST = 1000
#: Thrust is clamped to this (crazyflie.md; ``crtp_commander_rpyt.c`` MAX_THRUST).
MAX_THRUST = 60000
#: Setpoint age that levels the vehicle out while flying, s (``supervisor.c`` COMMANDER_WDT_TIMEOUT_STABILIZE).
WDT_LEVEL_OUT_S = 0.5
#: Setpoint age that cuts the motors and locks while flying, s (``supervisor.c`` COMMANDER_WDT_TIMEOUT_SHUTDOWN).
WDT_SHUTDOWN_S = 2.0
#: Low thrust must last this long before the supervisor says "not flying", s
#: (``supervisor.c`` IS_FLYING_HYSTERESIS_THRESHOLD).
IS_FLYING_HYSTERESIS_S = 2.0
#: Rate-loop output saturation (``attitude_pid_controller.c`` saturateSignedInt16: +/-INT16_MAX).
INT16_LIMIT = 32767
#: Largest motor command (``power_distribution_quadrotor.c`` powerDistributionCap: UINT16_MAX).
MOTOR_COMMAND_MAX = 65535
#: Idle thrust: 0 on a CF2.1 without arming (``power_distribution_quadrotor.c`` DEFAULT_IDLE_THRUST).
IDLE_THRUST = 0

#: Flight-mode values (``crtp_commander_rpyt.c`` RPYType).
STAB_MODE_RATE = 0
STAB_MODE_ANGLE = 1


class AxisMode(IntEnum):
    """Setpoint axis modes (``stabilizer_types.h`` stab_mode_t)."""

    DISABLE = 0
    ABS = 1
    VELOCITY = 2


class SupervisorState(IntEnum):
    """Supervisor states (``supervisor_state_machine.h``)."""

    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    READY_TO_FLY = 3
    FLYING = 4
    LANDED = 5
    RESET = 6
    WARNING_LEVEL_OUT = 7
    EXCEPT_FREE_FALL = 8
    LOCKED = 9


_MOTORS_ALLOWED = frozenset(
    {SupervisorState.READY_TO_FLY, SupervisorState.FLYING, SupervisorState.WARNING_LEVEL_OUT, SupervisorState.LANDED}
)


# ---- thrust mapping -----------------------------------------------------------------------------


class ThrustPreset(StrEnum):
    """Named motor-command -> rotor-force maps (crazyflie.md, "Thrust command <-> newtons")."""

    #: Firmware >= 2025.09: F_i = THRUST_MAX * cmd / 65535, THRUST_MAX = 0.12 N per motor.
    FW_2025_09 = "fw_2025_09"
    #: Firmware <= 2025.02 fit: total ~= 0.589 N * cmd / 65536, a quarter per motor.
    FW_2025_02 = "fw_2025_02"
    #: Linear, the configured hover command holds the configured weight.
    CALIBRATED = "calibrated"


#: THRUST_MAX per motor of firmware >= 2025.09, N (crazyflie.md; 0.1125 N in 2025.09 itself).
FW_2025_09_THRUST_MAX = 0.12
#: Total thrust per full-scale command of the firmware <= 2025.02 fit, N (crazyflie.md).
FW_2025_02_FULL_SCALE_TOTAL = 0.589
#: Full scale of the 2025.02 fit's command (crazyflie.md: "cmd / 65536").
_FW_2025_02_FULL_SCALE = 65536.0


@dataclass(frozen=True)
class ThrustMap:
    """Map from a capped motor command (0..65535) to a rotor force in N, per motor.

    Attributes:
        preset: Which formula (:class:`ThrustPreset`).
        thrust_max: ``fw_2025_09``: force of one motor at command 65535, N.
        full_scale_total: ``fw_2025_02``: total force of four motors at command 65536, N.
        hover_command: ``calibrated``: the base command that holds ``weight`` in hover.
        weight: ``calibrated``: the weight that ``hover_command`` holds, N.
    """

    preset: ThrustPreset = ThrustPreset.FW_2025_09
    thrust_max: float = FW_2025_09_THRUST_MAX
    full_scale_total: float = FW_2025_02_FULL_SCALE_TOTAL
    hover_command: float = 44200.0  # crazyflie.md: hover is about 44,200 at 33 g (fw >= 2025.09)
    weight: float = 0.033 * 9.81  # N, the seed's 33 g vehicle

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "preset", ThrustPreset(self.preset))
        except ValueError:
            raise ConfigError(
                f"thrust_map.preset = {self.preset!r} is unknown; allowed: {[p.value for p in ThrustPreset]}"
            ) from None
        for name in ("thrust_max", "full_scale_total", "hover_command", "weight"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"thrust_map.{name} = {value!r} must be a positive finite number")
        if self.hover_command > MOTOR_COMMAND_MAX:
            raise ConfigError(f"thrust_map.hover_command = {self.hover_command!r} must be at most {MOTOR_COMMAND_MAX}")

    @property
    def newtons_per_command(self) -> float:
        """Rotor force per unit of motor command, N (every preset is linear)."""
        if self.preset is ThrustPreset.FW_2025_09:
            return self.thrust_max / MOTOR_COMMAND_MAX
        if self.preset is ThrustPreset.FW_2025_02:
            return self.full_scale_total / 4.0 / _FW_2025_02_FULL_SCALE
        return self.weight / 4.0 / self.hover_command

    def force(self, command: np.ndarray | float) -> np.ndarray:
        """Per-motor force in N of motor command(s), clipped to 0..65535 first."""
        cmd = np.clip(np.asarray(command, dtype=float), 0.0, MOTOR_COMMAND_MAX)
        return cmd * self.newtons_per_command

    def command_for_total_force(self, total_force: float) -> float:
        """Base thrust command whose four equal motors give ``total_force`` N (not clamped)."""
        return total_force / 4.0 / self.newtons_per_command

    @property
    def max_total_force(self) -> float:
        """Collective force at the rpyt clamp MAX_THRUST = 60000, N."""
        return 4.0 * MAX_THRUST * self.newtons_per_command


# ---- parameters -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamSpec:
    """A firmware parameter the virtual Crazyflie offers.

    Attributes:
        group, name: As in the firmware TOC.
        type_code: Param TOC type (:data:`crtp.PARAM_TYPES`).
        default: Boot value.
        read_only: Read-only in the TOC.
        source: Where the parameter and its default come from.
    """

    group: str
    name: str
    type_code: int
    default: float
    read_only: bool = False
    source: str = ""

    @property
    def full_name(self) -> str:
        """``group.name``."""
        return f"{self.group}.{self.name}"


#: Default CF2 PID gains (crazyflie.md; firmware ``platform_defaults_cf2.h``).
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
    ParamSpec("stabilizer", "controller", crtp.PARAM_UINT8, 1, source="controller.c (1 = PID, the one emulated)"),
    ParamSpec("stabilizer", "estimator", crtp.PARAM_UINT8, 2, source="estimator.c (2 = Kalman; not emulated)"),
    ParamSpec("stabilizer", "stop", crtp.PARAM_UINT8, 0, source="supervisor.c paramEmergencyStop"),
    ParamSpec("flightmode", "stabModeRoll", crtp.PARAM_UINT8, STAB_MODE_ANGLE, source="crtp_commander_rpyt.c"),
    ParamSpec("flightmode", "stabModePitch", crtp.PARAM_UINT8, STAB_MODE_ANGLE, source="crtp_commander_rpyt.c"),
    ParamSpec("flightmode", "stabModeYaw", crtp.PARAM_UINT8, STAB_MODE_RATE, source="crtp_commander_rpyt.c"),
    *_gain_params(),
    ParamSpec("pid_attitude", "yawMaxDelta", crtp.PARAM_FLOAT, 0.0, source="attitude_pid_controller.c YAW_MAX_DELTA"),
    ParamSpec("pm", "lowVoltage", crtp.PARAM_FLOAT, 3.2, source="pm_stm32f4.c DEFAULT_BAT_LOW_VOLTAGE"),
    ParamSpec("pm", "criticalLowVoltage", crtp.PARAM_FLOAT, 3.0, source="pm_stm32f4.c DEFAULT_BAT_CRITICAL_LOW"),
    ParamSpec("firmware", "revision0", crtp.PARAM_UINT32, 0x20260800, read_only=True, source="virtual (version.c)"),
    ParamSpec("firmware", "revision1", crtp.PARAM_UINT16, 0, read_only=True, source="virtual (version.c)"),
    ParamSpec("firmware", "modified", crtp.PARAM_UINT8, 0, read_only=True, source="virtual (version.c)"),
)

_PARAM_BY_NAME = {p.full_name: p for p in FIRMWARE_PARAMS}


def coerce_param_value(spec: ParamSpec, value: float) -> float | int:
    """``value`` converted to the parameter's C type as the firmware stores it.

    Integers are truncated toward zero and wrapped to the type's width (a C assignment); floats
    are rounded to float32.

    Raises:
        ConfigError: a non-finite value for an integer parameter.
    """
    vtype = crtp.PARAM_TYPES[spec.type_code]
    if vtype.is_float:
        return float(np.float32(value))
    if not math.isfinite(float(value)):
        raise ConfigError(f"parameter {spec.full_name} is an integer; got {value!r}")
    packed = crtp.pack_value(vtype, value)
    return crtp.unpack_value(vtype, packed)


# ---- setpoints and PIDs -----------------------------------------------------------------------


@dataclass
class Setpoint:
    """The subset of the firmware's ``setpoint_t`` an rpyt or stop setpoint fills.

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

    def copy(self) -> Setpoint:
        """A copy."""
        return Setpoint(**self.__dict__)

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


def cap_angle(angle: float) -> float:
    """Wrap an angle to [-180, 180) deg (``controller_pid.c`` capAngle, without its unbounded loop)."""
    return (angle + 180.0) % 360.0 - 180.0


class Pid:
    """``pid.c`` PidObject and pidUpdate (no D filter; derivative of the measurement).

    Args:
        gains: (kp, ki, kd, kff, integral limit); an integral limit of 0 means none.
        dt: Update period, s.
        output_limit: Limit of the absolute output (``outputLimit``); 0 means none, as in pid.c.
    """

    __slots__ = (
        "deriv",
        "desired",
        "dt",
        "error",
        "i_limit",
        "integ",
        "kd",
        "kff",
        "ki",
        "kp",
        "output_limit",
        "prev_measured",
    )

    def __init__(self, gains: tuple[float, float, float, float, float], dt: float, output_limit: float = 0.0):
        self.kp, self.ki, self.kd, self.kff, self.i_limit = gains
        self.dt = dt
        self.output_limit = output_limit
        self.desired = 0.0
        self.error = 0.0
        self.prev_measured = 0.0
        self.integ = 0.0
        self.deriv = 0.0

    def reset(self, initial: float) -> None:
        """``pidReset(pid, initial)``."""
        self.error = 0.0
        self.prev_measured = initial
        self.integ = 0.0
        self.deriv = 0.0

    def update(self, desired: float, measured: float, is_yaw_angle: bool = False) -> float:
        """``pidSetDesired`` + ``pidUpdate``; yaw angles wrap error and derivative at +/-180 deg."""
        self.desired = desired
        error = desired - measured
        delta = -(measured - self.prev_measured)
        if is_yaw_angle:
            error = _wrap_once(error)
            delta = _wrap_once(delta)
        self.error = error
        deriv = delta / self.dt
        self.deriv = 0.0 if math.isnan(deriv) else deriv
        self.integ += error * self.dt
        if self.i_limit != 0:
            self.integ = min(self.i_limit, max(-self.i_limit, self.integ))
        out = self.kp * error + self.kd * self.deriv + self.ki * self.integ + self.kff * desired
        if self.output_limit != 0:
            out = min(self.output_limit, max(-self.output_limit, out))
        self.prev_measured = measured
        return out


def _wrap_once(value: float) -> float:
    """``pid.c``'s single +/-360 deg correction of a yaw error or derivative."""
    if value > 180.0:
        return value - 360.0
    if value < -180.0:
        return value + 360.0
    return value


def _saturate_int16(value: float) -> int:
    """``saturateSignedInt16`` (``attitude_pid_controller.c``): clamp to +/-32767, truncate."""
    if value > INT16_LIMIT:
        return INT16_LIMIT
    if value < -INT16_LIMIT:
        return -INT16_LIMIT
    if math.isnan(value):
        return 0
    return int(value)


class PositionController(Protocol):
    """What ``controllerPid`` calls at :data:`POSITION_RATE_HZ` for position setpoints.

    The firmware's is ``position_controller_pid.c`` (:class:`crazympc.baselines.pid.PositionPid`).
    """

    def reset(self, position: np.ndarray) -> None:
        """``positionControllerResetAllPID(x, y, z)``: forget integrators, start from ``position`` (m)."""
        ...

    def update(
        self, setpoint: Setpoint, position: np.ndarray, velocity: np.ndarray, yaw_deg: float
    ) -> tuple[float, float, float]:
        """One update from the state estimate (world position m, world velocity m/s, yaw deg).

        Returns:
            (roll deg, pitch deg in the legacy sign, base thrust command 0..65535).
        """
        ...


@dataclass
class FirmwareStats:
    """Counts of setpoints the firmware accepted or ignored."""

    rpyt_setpoints: int = 0
    stop_setpoints: int = 0
    notify_stops: int = 0
    ignored_while_locked: int = 0


@dataclass
class _ControllerState:
    attitude_desired: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rate_desired: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    output: tuple[int, int, int] = (0, 0, 0)  # roll, pitch, yaw after the yaw negation
    prev_modes: tuple[int, ...] = (0, 0, 0, 0, 0, 0)  # Setpoint.modes
    actuator_thrust: float = 0.0


class Firmware:
    """The emulated firmware: commander, supervisor, PID cascade, mixer, thrust map, motor lag.

    Drive it with the setpoint handlers (:meth:`handle_rpyt`, :meth:`handle_stop_setpoint`,
    :meth:`handle_notify_setpoint_stop`, :meth:`handle_position_setpoint`, or :meth:`handle_packet`
    for raw CRTP) and call :meth:`step` every :data:`CONTROL_DT` with the vehicle's attitude and
    body rates (and, for position setpoints, its position and world velocity).

    Args:
        thrust_map: Motor command -> rotor force map (default: ``fw_2025_09``).
        motor_time_constant: First-order lag of each rotor force, s (0 = no lag).
        position_controller: What runs at 100 Hz for position setpoints (None: they are refused).
        gyro_lpf_cutoff: Cutoff of a 2-pole Butterworth low-pass filter on the body rates the rate
            PIDs read, Hz (the firmware's is :data:`GYRO_LPF_CUTOFF_HZ`; here sampled at the 2 ms
            step, where the firmware filters at 1 kHz); 0 = off (the default, the true rates).
            Without motor lag the rate PIDs' D term is unstable at 500 Hz unless the rates are
            filtered.
    """

    def __init__(
        self,
        thrust_map: ThrustMap | None = None,
        motor_time_constant: float = 0.07,
        position_controller: PositionController | None = None,
        gyro_lpf_cutoff: float = 0.0,
    ):
        tau = motor_time_constant
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau < 0:
            raise ConfigError(f"motor_time_constant = {tau!r} s must be a finite number >= 0 (0 = no lag)")
        fc = gyro_lpf_cutoff
        nyquist = ATTITUDE_RATE_HZ / 2
        if isinstance(fc, bool) or not isinstance(fc, (int, float)) or not 0 <= fc < nyquist:
            raise ConfigError(f"gyro_lpf_cutoff = {fc!r} Hz must be >= 0 (0 = off) and below {nyquist:g} Hz")
        self.gyro_lpf_cutoff = float(fc)
        self._gyro_sos = butter(2, fc, fs=ATTITUDE_RATE_HZ, output="sos") if fc > 0 else None
        self.thrust_map = thrust_map or ThrustMap()
        self.motor_time_constant = float(tau)
        self.position_controller = position_controller
        self._lag_alpha = 1.0 if tau == 0 else 1.0 - math.exp(-CONTROL_DT / tau)
        self.reboot()

    # ---- lifecycle -----------------------------------------------------------------------------

    def reboot(self) -> None:
        """Power-cycle: thrust locked, supervisor unlocked, parameters at their defaults."""
        self.time = 0.0
        self.steps = 0
        self.stats = FirmwareStats()
        self.params: dict[str, float | int] = {p.full_name: p.default for p in FIRMWARE_PARAMS}
        self.thrust_locked = True
        self.setpoint = Setpoint()
        self._priority_disabled = True  # commander.c: priority starts at COMMANDER_PRIORITY_DISABLE
        self.supervisor_state = SupervisorState.NOT_INITIALIZED
        self._armed = False
        self._latest_thrust_time: float | None = None
        self._effective = Setpoint()
        self._ctl = _ControllerState()
        self._pids = {axis: Pid(g, CONTROL_DT) for axis, g in DEFAULT_GAINS.items()}
        for name in self.params:
            self._apply_param(name)
        self.motor_commands = np.zeros(4, dtype=np.int64)
        self.commanded_forces = np.zeros(4)
        self.motor_forces = np.zeros(4)
        self._gyro_zi = np.zeros((1, 2, 3))  # lpf2pInit: the delay elements start at 0

    # ---- parameters ----------------------------------------------------------------------------

    def set_param(self, full_name: str, value: float) -> float | int:
        """Set a parameter as a CRTP write does; returns the stored value.

        Raises:
            ConfigError: unknown or read-only parameter, or a non-finite integer value.
        """
        spec = _PARAM_BY_NAME.get(full_name)
        if spec is None:
            raise ConfigError(f"unknown parameter {full_name!r}; available: {sorted(_PARAM_BY_NAME)}")
        if spec.read_only:
            raise ConfigError(f"parameter {full_name!r} is read-only")
        stored = coerce_param_value(spec, value)
        if isinstance(stored, float) and not math.isfinite(stored):
            return self.params[full_name]  # a NaN/inf gain would poison the PIDs: keep the old value
        self.params[full_name] = stored
        self._apply_param(full_name)
        return stored

    def _apply_param(self, full_name: str) -> None:
        group, _, name = full_name.partition(".")
        if group not in ("pid_rate", "pid_attitude") or name == "yawMaxDelta":
            return
        axis, _, gain = name.partition("_")
        pid = self._pids[("rate_" if group == "pid_rate" else "att_") + axis]
        setattr(pid, gain, float(self.params[full_name]))

    # ---- setpoint input ------------------------------------------------------------------------

    @property
    def is_locked(self) -> bool:
        """True once the supervisor has locked (motors off until :meth:`reboot`)."""
        return self.supervisor_state is SupervisorState.LOCKED

    def handle_rpyt(self, roll: float, pitch_wire: float, yawrate_wire: float, thrust: int) -> None:
        """A port-3 rpyt setpoint with the values as on the wire (``crtp_commander_rpyt.c``).

        Args:
            roll: deg.
            pitch_wire: deg, legacy sign (cflib sends ``-pitch``).
            yawrate_wire: deg/s as sent; the firmware inverts it in rate mode, or takes it as an
                absolute yaw in deg in angle mode.
            thrust: 0..65535.
        """
        self.stats.rpyt_setpoints += 1
        if self.is_locked:
            self.stats.ignored_while_locked += 1  # accepted by the commander, overridden by the supervisor
        if self._priority_disabled:
            self.thrust_locked = True
        if thrust == 0:
            self.thrust_locked = False
        if self.thrust_locked or thrust < MIN_THRUST:
            base = 0.0
        else:
            base = float(min(thrust, MAX_THRUST))
        sp = Setpoint(thrust=base)
        if self.params["flightmode.stabModeRoll"] == STAB_MODE_RATE:
            sp.mode_roll, sp.roll_rate = AxisMode.VELOCITY, roll
        else:
            sp.mode_roll, sp.roll = AxisMode.ABS, roll
        if self.params["flightmode.stabModePitch"] == STAB_MODE_RATE:
            sp.mode_pitch, sp.pitch_rate = AxisMode.VELOCITY, pitch_wire
        else:
            sp.mode_pitch, sp.pitch = AxisMode.ABS, pitch_wire
        if self.params["flightmode.stabModeYaw"] == STAB_MODE_RATE:
            sp.mode_yaw, sp.yaw_rate = AxisMode.VELOCITY, -yawrate_wire  # "legacy rate input is inverted"
        else:
            sp.mode_yaw, sp.yaw = AxisMode.ABS, yawrate_wire
        self._set_setpoint(sp)

    def handle_position_setpoint(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        """A generic-commander position setpoint (``send_position_setpoint``, ``positionDecoder``).

        Position (m, world) and yaw (deg, absolute) controlled; roll and pitch come from the
        position controller.

        Raises:
            ConfigError: no position controller, or a non-finite value.
        """
        if self.position_controller is None:
            raise ConfigError("position setpoints need a position controller (Firmware(position_controller=...))")
        values = (x, y, z, yaw_deg)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise ConfigError(f"position setpoint (x, y, z, yaw_deg) must be finite numbers, got {values!r}")
        sp = Setpoint(
            mode_x=AxisMode.ABS,
            mode_y=AxisMode.ABS,
            mode_z=AxisMode.ABS,
            position=(float(x), float(y), float(z)),
            mode_yaw=AxisMode.ABS,
            yaw=float(yaw_deg),
        )
        self._set_setpoint(sp)

    def handle_stop_setpoint(self) -> None:
        """Generic-commander stop setpoint (port 7 type 0): the all-zero setpoint, motors stop."""
        self.stats.stop_setpoints += 1
        self._set_setpoint(Setpoint())

    def handle_notify_setpoint_stop(self, remain_valid_ms: int = 0) -> None:
        """``send_notify_setpoint_stop``: the current setpoint expires ``remain_valid_ms`` ms from now.

        As ``commanderNotifySetpointsStop`` (``commander.c``): the setpoint's timestamp is set back
        so that it reaches the 2 s watchdog after ``remain_valid_ms`` (clamped to 0..2000 ms here,
        where the firmware's unsigned arithmetic would misbehave), and the priority is relaxed.
        """
        self.stats.notify_stops += 1
        remain = min(max(float(remain_valid_ms) / 1000.0, 0.0), WDT_SHUTDOWN_S)
        setback = min(WDT_SHUTDOWN_S - remain, self.time)
        self.setpoint.timestamp = self.time - setback

    def handle_packet(self, port: int, channel: int, payload: bytes) -> bool:
        """Feed a raw commander packet (port 3 rpyt, port 7 stop / notify-stop).

        Returns:
            True if it was a supported setpoint and was applied.

        Raises:
            crtp.CrtpError: a supported packet type with a malformed payload.
        """
        if port == crtp.Port.COMMANDER and channel == 0:
            sp = crtp.decode_rpyt(payload)
            self.handle_rpyt(sp.roll, sp.pitch, sp.yawrate, sp.thrust)
            return True
        if port == crtp.Port.COMMANDER_GENERIC and channel == 0:
            if not payload:
                raise crtp.CrtpError("generic setpoint without a type byte")
            if payload[0] == crtp.GENERIC_TYPE_STOP:
                if len(payload) != 1:
                    raise crtp.CrtpError(f"stop setpoint must be 1 byte, got {len(payload)}")
                self.handle_stop_setpoint()
                return True
            return False
        if port == crtp.Port.COMMANDER_GENERIC and channel == crtp.META_COMMAND_CHANNEL:
            self.handle_notify_setpoint_stop(crtp.decode_notify_stop(payload))
            return True
        return False

    def _set_setpoint(self, sp: Setpoint) -> None:
        """``commanderSetSetpoint`` at CRTP priority (always >= the current one here)."""
        sp.timestamp = self.time
        self.setpoint = sp
        self._priority_disabled = False

    # ---- status --------------------------------------------------------------------------------

    @property
    def setpoint_age(self) -> float:
        """Time since the current setpoint was accepted, s."""
        return self.time - self.setpoint.timestamp

    @property
    def effective_setpoint(self) -> Setpoint:
        """The setpoint the controller used in the last step, after the supervisor's override."""
        return self._effective.copy()

    @property
    def attitude_desired(self) -> tuple[float, float, float]:
        """Controller attitude target (roll, pitch legacy sign, yaw), deg."""
        a = self._ctl.attitude_desired
        return a[0], a[1], a[2]

    @property
    def control_output(self) -> tuple[int, int, int]:
        """Rate-loop outputs (roll, pitch, yaw) fed to the mixer, yaw already negated."""
        return self._ctl.output

    @property
    def base_thrust(self) -> float:
        """The controller's base thrust command of the last step."""
        return self._ctl.actuator_thrust

    @property
    def motors_allowed(self) -> bool:
        """``supervisorAreMotorsAllowedToRun``."""
        return self.supervisor_state in _MOTORS_ALLOWED

    @property
    def is_flying(self) -> bool:
        """The supervisor's is-flying flag (Flying or Warning-level-out state)."""
        return self.supervisor_state in (SupervisorState.FLYING, SupervisorState.WARNING_LEVEL_OUT)

    @property
    def supervisor_info(self) -> int:
        """The ``supervisor.info`` bitfield (``supervisor.c`` updateLogData)."""
        bits = 0
        if self.supervisor_state is SupervisorState.PRE_FLIGHT_CHECKS_PASSED:
            bits |= 0x0001  # can be armed
        if self._armed:
            bits |= 0x0002  # is armed
        bits |= 0x0004  # auto arm (CF2.1 default, no CONFIG_MOTORS_REQUIRE_ARMING)
        if self.motors_allowed:
            bits |= 0x0008  # can fly
        if self.is_flying:
            bits |= 0x0010
        if self.is_locked:
            bits |= 0x0040
        return bits

    # ---- the 2 ms step -------------------------------------------------------------------------

    def step(
        self,
        attitude_deg: tuple[float, float, float],
        gyro_deg: tuple[float, float, float],
        position: np.ndarray | None = None,
        velocity: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance one control period and return the four rotor forces, N (after the motor lag).

        Args:
            attitude_deg: Right-handed ZYX (roll, pitch, yaw) of the vehicle, deg.
            gyro_deg: Body rates (x, y, z), deg/s.
            position: Estimated position (3,), m, world frame (needed for position setpoints).
            velocity: Estimated velocity (3,), m/s, WORLD frame (needed for position setpoints).

        Raises:
            ConfigError: a position setpoint is active and the position or velocity is missing.
        """
        self.steps += 1
        self.time = self.steps * CONTROL_DT
        sp = self.setpoint.copy()
        if self.steps % _SUPERVISOR_EVERY == 0:
            self._supervisor_update(sp)
        sp = self._override(sp)
        self._effective = sp
        roll, pitch_rh, yaw = attitude_deg
        state = (roll, -pitch_rh, yaw)  # legacy: pitch inverted (estimator -> state_t)
        if self._gyro_sos is not None:
            filtered, self._gyro_zi = sosfilt(
                self._gyro_sos, np.asarray(gyro_deg, dtype=float)[None, :], 0, self._gyro_zi
            )
            gyro_deg = (float(filtered[0, 0]), float(filtered[0, 1]), float(filtered[0, 2]))
        self._controller(sp, state, gyro_deg, position, velocity)
        if self.motors_allowed:
            self.motor_commands = self._mix()
        else:
            self.motor_commands = np.zeros(4, dtype=np.int64)
        self.commanded_forces = self.thrust_map.force(self.motor_commands)
        self.motor_forces = self.motor_forces + self._lag_alpha * (self.commanded_forces - self.motor_forces)
        return self.motor_forces.copy()

    def _supervisor_update(self, sp: Setpoint) -> None:
        """``supervisorUpdate`` + ``supervisorStateUpdate`` (no tumble check, auto-arming)."""
        t = self.time
        if np.any(self.motor_commands > IDLE_THRUST):
            self._latest_thrust_time = t
        is_flying = self._latest_thrust_time is not None and t - self._latest_thrust_time < IS_FLYING_HYSTERESIS_S
        age = t - sp.timestamp
        wdt_warning = age > WDT_LEVEL_OUT_S
        wdt_timeout = age > WDT_SHUTDOWN_S
        estop = self.params["stabilizer.stop"] != 0
        armed = self._armed
        S = SupervisorState
        s = self.supervisor_state
        new = s
        if s is S.NOT_INITIALIZED:
            new = S.PRE_FLIGHT_CHECKS_NOT_PASSED
        elif s is S.PRE_FLIGHT_CHECKS_NOT_PASSED:
            new = S.EXCEPT_FREE_FALL if estop else S.PRE_FLIGHT_CHECKS_PASSED
        elif s is S.PRE_FLIGHT_CHECKS_PASSED:
            if estop:
                new = S.EXCEPT_FREE_FALL
            elif armed:
                new = S.READY_TO_FLY
        elif s is S.READY_TO_FLY:
            if estop:
                new = S.EXCEPT_FREE_FALL
            elif not armed:
                new = S.PRE_FLIGHT_CHECKS_NOT_PASSED
            elif is_flying:
                new = S.FLYING
        elif s is S.FLYING:
            if wdt_timeout or estop or not armed:
                new = S.EXCEPT_FREE_FALL
            elif wdt_warning:
                new = S.WARNING_LEVEL_OUT
            elif not is_flying:
                new = S.LANDED
        elif s is S.WARNING_LEVEL_OUT:
            if wdt_timeout or estop or not armed:
                new = S.EXCEPT_FREE_FALL
            elif not wdt_warning:
                new = S.FLYING
        elif s is S.LANDED:
            new = S.RESET
        elif s is S.RESET:
            new = S.PRE_FLIGHT_CHECKS_NOT_PASSED
        elif s is S.EXCEPT_FREE_FALL:
            new = S.LOCKED
        if new is not s:
            self.supervisor_state = new
            if new not in _MOTORS_ALLOWED:
                self._armed = False
            if new is S.PRE_FLIGHT_CHECKS_PASSED:
                self._armed = True  # AUTO_ARMING (postTransitionActions)

    def _override(self, sp: Setpoint) -> Setpoint:
        """``supervisorOverrideSetpoint``."""
        S = SupervisorState
        s = self.supervisor_state
        if s in (S.READY_TO_FLY, S.LANDED, S.FLYING):
            return sp
        if s is S.WARNING_LEVEL_OUT:
            sp.mode_x = sp.mode_y = AxisMode.DISABLE  # z kept as it is
            sp.mode_roll, sp.mode_pitch, sp.mode_yaw = AxisMode.ABS, AxisMode.ABS, AxisMode.VELOCITY
            sp.roll = sp.pitch = 0.0
            sp.yaw_rate = 0.0
            return sp  # thrust kept
        return Setpoint(timestamp=sp.timestamp)  # null setpoint: motors stop

    def _reset_pids(self, state: tuple[float, float, float], position: np.ndarray | None = None) -> None:
        """``controllerPidReinitialize``: position (if any) and attitude PIDs."""
        if self.position_controller is not None:
            self.position_controller.reset(np.zeros(3) if position is None else np.asarray(position, dtype=float))
        roll, pitch, yaw = state
        self._pids["att_roll"].reset(roll)
        self._pids["att_pitch"].reset(pitch)
        self._pids["att_yaw"].reset(yaw)
        for axis in ("rate_roll", "rate_pitch", "rate_yaw"):
            self._pids[axis].reset(0.0)
        self._ctl.attitude_desired[0] = roll
        self._ctl.attitude_desired[1] = pitch

    def _controller(
        self,
        sp: Setpoint,
        state: tuple[float, float, float],
        gyro_deg: tuple[float, float, float],
        position: np.ndarray | None,
        velocity: np.ndarray | None,
    ) -> None:
        """``controllerPid`` at the attitude rate (every call)."""
        ctl, pids = self._ctl, self._pids
        modes = sp.modes
        if modes != ctl.prev_modes:
            ctl.prev_modes = modes
            self._reset_pids(state, position)
        att = ctl.attitude_desired
        if sp.mode_yaw is AxisMode.VELOCITY:
            att[2] = cap_angle(att[2] + sp.yaw_rate * CONTROL_DT)
            max_delta = float(self.params["pid_attitude.yawMaxDelta"])
            if max_delta != 0.0:
                delta = cap_angle(att[2] - state[2])
                if delta > max_delta:
                    att[2] = state[2] + max_delta
                elif delta < -max_delta:
                    att[2] = state[2] - max_delta
        elif sp.mode_yaw is AxisMode.ABS:
            att[2] = sp.yaw
        att[2] = cap_angle(att[2])
        # RATE_DO_EXECUTE(POSITION_RATE): the first step is stabilizer tick 0. The firmware runs the
        # position controller whatever the mode and overwrites its outputs below; it is called here
        # only when they are used (the same outputs: a mode change resets its PIDs).
        if sp.uses_position and (self.steps - 1) % POSITION_EVERY == 0:
            pc = self.position_controller
            if pc is None:
                raise ConfigError("a position setpoint is active but the firmware has no position controller")
            if position is None or velocity is None:
                raise ConfigError("position setpoints need the position and world velocity in Firmware.step")
            roll_pc, pitch_pc, thrust_pc = pc.update(
                sp, np.asarray(position, dtype=float), np.asarray(velocity, dtype=float), state[2]
            )
            att[0], att[1], ctl.actuator_thrust = roll_pc, pitch_pc, thrust_pc
        if sp.mode_z is AxisMode.DISABLE:
            ctl.actuator_thrust = sp.thrust  # manual thrust
        if sp.mode_x is AxisMode.DISABLE or sp.mode_y is AxisMode.DISABLE:
            att[0], att[1] = sp.roll, sp.pitch
        rate = ctl.rate_desired
        rate[0] = pids["att_roll"].update(att[0], state[0])
        rate[1] = pids["att_pitch"].update(att[1], state[1])
        rate[2] = pids["att_yaw"].update(att[2], state[2], is_yaw_angle=True)
        if sp.mode_roll is AxisMode.VELOCITY:
            rate[0] = sp.roll_rate
        if sp.mode_pitch is AxisMode.VELOCITY:
            rate[1] = sp.pitch_rate
        gx, gy, gz = gyro_deg
        out_roll = _saturate_int16(pids["rate_roll"].update(rate[0], gx))
        out_pitch = _saturate_int16(pids["rate_pitch"].update(rate[1], -gy))  # legacy pitch rate
        out_yaw = _saturate_int16(pids["rate_yaw"].update(rate[2], gz))
        ctl.output = (out_roll, out_pitch, -out_yaw)  # control->yaw = -control->yaw
        if ctl.actuator_thrust == 0:
            ctl.output = (0, 0, 0)
            self._reset_pids(state, position)
            att[2] = state[2]  # reset the yaw target for rate control

    def _mix(self) -> np.ndarray:
        """``powerDistributionLegacy`` + ``powerDistributionCap``: motor commands 0..65535."""
        roll, pitch, yaw = self._ctl.output
        thrust = self._ctl.actuator_thrust
        r = int(roll / 2.0)  # int16_t r = control->roll / 2.0f (truncation)
        p = int(pitch / 2.0)
        raw = np.array(
            [
                int(thrust - r + p + yaw),
                int(thrust - r - p - yaw),
                int(thrust + r - p + yaw),
                int(thrust + r + p - yaw),
            ],
            dtype=np.int64,
        )
        highest = max(0, int(raw.max()))
        reduction = highest - MOTOR_COMMAND_MAX if highest > MOTOR_COMMAND_MAX else 0
        return np.maximum(raw - reduction, IDLE_THRUST)
