"""Emulation of the Crazyflie 2.1 firmware behind the radio: pure, stateful, no sockets.

What a legacy rpyt setpoint (``cf.commander.send_setpoint``) goes through on the vehicle, in the
order of the firmware's 1 kHz stabilizer loop, stepped here in 2 ms attitude periods
(:data:`~crazympc.firmware.rates.CONTROL_DT`); :class:`Firmware` is that loop, each stage its module:

1. the commander (:mod:`~crazympc.firmware.commander`): thrust lock, threshold and clamp, the
   flight modes, the inverted legacy yaw rate;
2. the supervisor at 25 Hz (:mod:`~crazympc.firmware.supervisor`): auto-arming, is-flying, the
   500 ms / 2 s commander watchdog, ``stabilizer.stop``;
3. the PID cascade at 500 Hz (:mod:`~crazympc.firmware.controller_pid`), with an optional 2-pole
   gyro low-pass filter and a pluggable position controller for position setpoints;
4. the legacy mixer and cap (:mod:`~crazympc.firmware.power_distribution`);
5. the thrust map from motor command to rotor force in N (:class:`crazympc.setpoint.ThrustMap`, the
   presets of docs/crazyflie.md), then a first-order motor lag.

:meth:`Firmware.step` takes the right-handed attitude and the body rates (as
:mod:`crazympc.dynamics` defines them) and converts them to the legacy convention (pitch negated).
The position controller itself is not in this package (the PID one is
:class:`crazympc.baselines.pid.PositionPid`); without one, position setpoints are refused.

Not emulated: velocity, althold and poshold setpoints, the high-level commander, tumble
detection, arming requests (CF2.1 auto-arms), the IMU low-pass filters and the PID D-term filters
(the latter off by default in ``attitude_pid_controller.c``), the state estimator (the controller
sees the true state), and battery-voltage effects on thrust (the presets describe
battery-compensated firmware).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import butter, sosfilt

from crazympc.errors import ConfigError
from crazympc.firmware import crtp
from crazympc.firmware.commander import (
    FirmwareSetpoint,
    FirmwareStats,
    base_thrust,
    position_setpoint,
    rpyt_setpoint,
)
from crazympc.firmware.controller_pid import PidCascade, PositionController
from crazympc.firmware.params import FIRMWARE_PARAMS, PARAM_BY_NAME, check_param_write
from crazympc.firmware.power_distribution import IDLE_THRUST, mix_legacy
from crazympc.firmware.rates import ATTITUDE_RATE_HZ, CONTROL_DT, SUPERVISOR_EVERY
from crazympc.firmware.supervisor import (
    IS_FLYING_HYSTERESIS_S,
    MOTORS_ALLOWED,
    WDT_LEVEL_OUT_S,
    WDT_SHUTDOWN_S,
    SupervisorState,
    next_state,
    override_setpoint,
    supervisor_info,
)
from crazympc.setpoint import ThrustMap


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
            PIDs read, Hz (the firmware's is :data:`~crazympc.firmware.rates.GYRO_LPF_CUTOFF_HZ`;
            here sampled at the 2 ms step, where the firmware filters at 1 kHz); 0 = off (the
            default, the true rates). Without motor lag the rate PIDs' D term is unstable at 500 Hz
            unless the rates are filtered.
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
        self.setpoint = FirmwareSetpoint()
        self._priority_disabled = True  # commander.c: priority starts at COMMANDER_PRIORITY_DISABLE
        self.supervisor_state = SupervisorState.NOT_INITIALIZED
        self._armed = False
        self._latest_thrust_time: float | None = None
        self._effective = FirmwareSetpoint()
        self._ctl = PidCascade()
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
            ConfigError: unknown parameter.
            ParamRejected: a write the firmware refuses (read-only, non-finite, outside the allowed
                values: :func:`~crazympc.firmware.params.check_param_write`); nothing changes.
        """
        spec = PARAM_BY_NAME.get(full_name)
        if spec is None:
            raise ConfigError(f"unknown parameter {full_name!r}; available: {sorted(PARAM_BY_NAME)}")
        stored = check_param_write(spec, value)
        self.params[full_name] = stored
        self._apply_param(full_name)
        return stored

    def _apply_param(self, full_name: str) -> None:
        group, _, name = full_name.partition(".")
        if group not in ("pid_rate", "pid_attitude") or name == "yawMaxDelta":
            return
        axis, _, gain = name.partition("_")
        pid = self._ctl.pids[("rate_" if group == "pid_rate" else "att_") + axis]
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
        base = base_thrust(thrust, self.thrust_locked)
        self._set_setpoint(rpyt_setpoint(roll, pitch_wire, yawrate_wire, base, self.params))

    def handle_position_setpoint(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        """A generic-commander position setpoint (``send_position_setpoint``, ``positionDecoder``).

        Position (m, world) and yaw (deg, absolute) controlled; roll and pitch come from the
        position controller.

        Raises:
            ConfigError: no position controller, or a non-finite value.
        """
        if self.position_controller is None:
            raise ConfigError("position setpoints need a position controller (Firmware(position_controller=...))")
        self._set_setpoint(position_setpoint(x, y, z, yaw_deg))

    def handle_stop_setpoint(self) -> None:
        """Generic-commander stop setpoint (port 7 type 0): the all-zero setpoint, motors stop."""
        self.stats.stop_setpoints += 1
        self._set_setpoint(FirmwareSetpoint())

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
            crtp.NonFiniteSetpoint: NaN or infinity in a float field of an rpyt or generic setpoint
                (nothing changes).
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
            crtp.check_generic_setpoint_finite(payload)
            return False
        if port == crtp.Port.COMMANDER_GENERIC and channel == crtp.META_COMMAND_CHANNEL:
            self.handle_notify_setpoint_stop(crtp.decode_notify_stop(payload))
            return True
        return False

    def _set_setpoint(self, sp: FirmwareSetpoint) -> None:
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
    def effective_setpoint(self) -> FirmwareSetpoint:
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
        return self.supervisor_state in MOTORS_ALLOWED

    @property
    def is_flying(self) -> bool:
        """The supervisor's is-flying flag (Flying or Warning-level-out state)."""
        return self.supervisor_state in (SupervisorState.FLYING, SupervisorState.WARNING_LEVEL_OUT)

    @property
    def supervisor_info(self) -> int:
        """The ``supervisor.info`` bitfield (``supervisor.c`` updateLogData)."""
        return supervisor_info(self.supervisor_state, self._armed)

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
        if self.steps % SUPERVISOR_EVERY == 0:
            self._supervisor_update(sp)
        sp = override_setpoint(sp, self.supervisor_state)
        self._effective = sp
        roll, pitch_rh, yaw = attitude_deg
        state = (roll, -pitch_rh, yaw)  # legacy: pitch inverted (estimator -> state_t)
        if self._gyro_sos is not None:
            filtered, self._gyro_zi = sosfilt(
                self._gyro_sos, np.asarray(gyro_deg, dtype=float)[None, :], 0, self._gyro_zi
            )
            gyro_deg = (float(filtered[0, 0]), float(filtered[0, 1]), float(filtered[0, 2]))
        yaw_max_delta = float(self.params["pid_attitude.yawMaxDelta"])
        self._ctl.update(
            sp, state, gyro_deg, self.steps - 1, yaw_max_delta, self.position_controller, position, velocity
        )
        if self.motors_allowed:
            self.motor_commands = mix_legacy(self._ctl.output, self._ctl.actuator_thrust)
        else:
            self.motor_commands = np.zeros(4, dtype=np.int64)
        self.commanded_forces = self.thrust_map.motor_force(self.motor_commands)
        self.motor_forces = self.motor_forces + self._lag_alpha * (self.commanded_forces - self.motor_forces)
        return self.motor_forces.copy()

    def _supervisor_update(self, sp: FirmwareSetpoint) -> None:
        """``supervisorUpdate`` + ``supervisorStateUpdate`` (no tumble check, auto-arming)."""
        t = self.time
        if np.any(self.motor_commands > IDLE_THRUST):
            self._latest_thrust_time = t
        age = t - sp.timestamp
        s = self.supervisor_state
        new = next_state(
            s,
            estop=self.params["stabilizer.stop"] != 0,
            armed=self._armed,
            is_flying=self._latest_thrust_time is not None and t - self._latest_thrust_time < IS_FLYING_HYSTERESIS_S,
            wdt_warning=age > WDT_LEVEL_OUT_S,
            wdt_timeout=age > WDT_SHUTDOWN_S,
        )
        if new is not s:
            self.supervisor_state = new
            if new not in MOTORS_ALLOWED:
                self._armed = False
            if new is SupervisorState.PRE_FLIGHT_CHECKS_PASSED:
                self._armed = True  # AUTO_ARMING (postTransitionActions)
