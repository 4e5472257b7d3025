"""The PID cascade at 500 Hz: ``controller_pid.c`` + ``attitude_pid_controller.c`` + ``pid.c``.

The yaw rate is integrated into a yaw-angle target, attitude PID -> rate PID (measured-value
derivative, yaw error wrapped), rate outputs saturated to +/-32767, yaw output negated, everything
reset while the thrust is 0 or the setpoint mode changes. With position setpoints a pluggable
:class:`PositionController` runs at 100 Hz and sets the roll/pitch target and the base thrust, as
``positionController`` does inside ``controllerPid``. Angles are in the firmware's legacy
convention: roll and yaw right-handed, pitch negated (positive = nose up). No D-term filters
(off by default in ``attitude_pid_controller.c``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from crazympc.errors import ConfigError
from crazympc.firmware.commander import AxisMode, FirmwareSetpoint
from crazympc.firmware.params import DEFAULT_GAINS
from crazympc.firmware.rates import CONTROL_DT, POSITION_EVERY

#: Rate-loop output saturation (``attitude_pid_controller.c`` saturateSignedInt16: +/-INT16_MAX).
INT16_LIMIT = 32767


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


def saturate_int16(value: float) -> int:
    """``saturateSignedInt16`` (``attitude_pid_controller.c``): clamp to +/-32767, truncate."""
    if value > INT16_LIMIT:
        return INT16_LIMIT
    if value < -INT16_LIMIT:
        return -INT16_LIMIT
    if math.isnan(value):
        return 0
    return int(value)


class PositionController(Protocol):
    """What ``controllerPid`` calls at :data:`~crazympc.firmware.rates.POSITION_RATE_HZ` for position setpoints.

    The firmware's is ``position_controller_pid.c`` (:class:`crazympc.baselines.pid.PositionPid`).
    """

    def reset(self, position: np.ndarray) -> None:
        """``positionControllerResetAllPID(x, y, z)``: forget integrators, start from ``position`` (m)."""
        ...

    def update(
        self, setpoint: FirmwareSetpoint, position: np.ndarray, velocity: np.ndarray, yaw_deg: float
    ) -> tuple[float, float, float]:
        """One update from the state estimate (world position m, world velocity m/s, yaw deg).

        Returns:
            (roll deg, pitch deg in the legacy sign, base thrust command 0..65535).
        """
        ...


@dataclass
class PidCascade:
    """``controllerPid``'s state: the six attitude and rate PIDs and what the last update produced.

    Attributes:
        pids: ``att_roll`` ... ``rate_yaw`` (:data:`~crazympc.firmware.params.DEFAULT_GAINS` at boot).
        attitude_desired: Attitude target (roll, pitch legacy sign, yaw), deg.
        rate_desired: Rate target (roll, pitch, yaw), deg/s.
        output: Rate-loop outputs (roll, pitch, yaw) fed to the mixer, after the yaw negation.
        prev_modes: The setpoint modes of the last update (:attr:`FirmwareSetpoint.modes`).
        actuator_thrust: The base thrust command of the last update.
    """

    pids: dict[str, Pid] = field(default_factory=lambda: {a: Pid(g, CONTROL_DT) for a, g in DEFAULT_GAINS.items()})
    attitude_desired: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rate_desired: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    output: tuple[int, int, int] = (0, 0, 0)
    prev_modes: tuple[int, ...] = (0, 0, 0, 0, 0, 0)
    actuator_thrust: float = 0.0

    def reset(
        self,
        state: tuple[float, float, float],
        position_controller: PositionController | None,
        position: np.ndarray | None = None,
    ) -> None:
        """``controllerPidReinitialize``: position (if any) and attitude PIDs."""
        if position_controller is not None:
            position_controller.reset(np.zeros(3) if position is None else np.asarray(position, dtype=float))
        roll, pitch, yaw = state
        self.pids["att_roll"].reset(roll)
        self.pids["att_pitch"].reset(pitch)
        self.pids["att_yaw"].reset(yaw)
        for axis in ("rate_roll", "rate_pitch", "rate_yaw"):
            self.pids[axis].reset(0.0)
        self.attitude_desired[0] = roll
        self.attitude_desired[1] = pitch

    def update(
        self,
        sp: FirmwareSetpoint,
        state: tuple[float, float, float],
        gyro_deg: tuple[float, float, float],
        tick: int,
        yaw_max_delta: float,
        position_controller: PositionController | None = None,
        position: np.ndarray | None = None,
        velocity: np.ndarray | None = None,
    ) -> None:
        """``controllerPid`` at the attitude rate (every call); ``tick`` counts from 0 at boot.

        Raises:
            ConfigError: a position setpoint without a position controller, position or velocity.
        """
        if sp.modes != self.prev_modes:
            self.prev_modes = sp.modes
            self.reset(state, position_controller, position)
        self._yaw_target(sp, state[2], yaw_max_delta)
        att = self.attitude_desired
        # RATE_DO_EXECUTE(POSITION_RATE): the first step is stabilizer tick 0. The firmware runs the
        # position controller whatever the mode and overwrites its outputs below; it is called here
        # only when they are used (the same outputs: a mode change resets its PIDs).
        if sp.uses_position and tick % POSITION_EVERY == 0:
            if position_controller is None:
                raise ConfigError("a position setpoint is active but the firmware has no position controller")
            if position is None or velocity is None:
                raise ConfigError("position setpoints need the position and world velocity in Firmware.step")
            roll_pc, pitch_pc, thrust_pc = position_controller.update(
                sp, np.asarray(position, dtype=float), np.asarray(velocity, dtype=float), state[2]
            )
            att[0], att[1], self.actuator_thrust = roll_pc, pitch_pc, thrust_pc
        if sp.mode_z is AxisMode.DISABLE:
            self.actuator_thrust = sp.thrust  # manual thrust
        if sp.mode_x is AxisMode.DISABLE or sp.mode_y is AxisMode.DISABLE:
            att[0], att[1] = sp.roll, sp.pitch
        self._rates(sp, state, gyro_deg)
        if self.actuator_thrust == 0:
            self.output = (0, 0, 0)
            self.reset(state, position_controller, position)
            att[2] = state[2]  # reset the yaw target for rate control

    def _yaw_target(self, sp: FirmwareSetpoint, yaw: float, max_delta: float) -> None:
        """The yaw-angle target: the yaw rate integrated (within ``yawMaxDelta`` of ``yaw``) or absolute."""
        att = self.attitude_desired
        if sp.mode_yaw is AxisMode.VELOCITY:
            att[2] = cap_angle(att[2] + sp.yaw_rate * CONTROL_DT)
            if max_delta != 0.0:
                delta = cap_angle(att[2] - yaw)
                if delta > max_delta:
                    att[2] = yaw + max_delta
                elif delta < -max_delta:
                    att[2] = yaw - max_delta
        elif sp.mode_yaw is AxisMode.ABS:
            att[2] = sp.yaw
        att[2] = cap_angle(att[2])

    def _rates(
        self, sp: FirmwareSetpoint, state: tuple[float, float, float], gyro_deg: tuple[float, float, float]
    ) -> None:
        """Attitude PIDs -> rate targets (or the setpoint's rates), rate PIDs -> saturated outputs."""
        att, rate, pids = self.attitude_desired, self.rate_desired, self.pids
        rate[0] = pids["att_roll"].update(att[0], state[0])
        rate[1] = pids["att_pitch"].update(att[1], state[1])
        rate[2] = pids["att_yaw"].update(att[2], state[2], is_yaw_angle=True)
        if sp.mode_roll is AxisMode.VELOCITY:
            rate[0] = sp.roll_rate
        if sp.mode_pitch is AxisMode.VELOCITY:
            rate[1] = sp.pitch_rate
        gx, gy, gz = gyro_deg
        out_roll = saturate_int16(pids["rate_roll"].update(rate[0], gx))
        out_pitch = saturate_int16(pids["rate_pitch"].update(rate[1], -gy))  # legacy pitch rate
        out_yaw = saturate_int16(pids["rate_yaw"].update(rate[2], gz))
        self.output = (out_roll, out_pitch, -out_yaw)  # control->yaw = -control->yaw
