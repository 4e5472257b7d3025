"""The Crazyflie's own cascaded PID position controller, with its default gains, on the emulated firmware.

What a Crazyflie 2.x does with a position setpoint (``cf.commander.send_position_setpoint``, the
generic commander's position packet) and the PID controller (``stabilizer.controller = 1``):

1. ``position_controller_pid.c`` at 100 Hz (:class:`PositionPid`): position PID -> velocity
   setpoint (each axis limited to 1.1 m/s), velocity PID -> roll/pitch target (limited to 20 deg)
   and ``thrust = 1000 * PID_vz + 36000`` (at least 20000, at most 65535), x and y in the
   yaw-aligned body frame, z in the world frame;
2. the attitude PID, rate PID, legacy mixer and thrust map at 500 Hz of
   :class:`~crazympc.firmware.firmware.Firmware` (the same emulation the virtual Crazyflie
   flies), which calls :class:`PositionPid` through its
   :class:`~crazympc.firmware.controller_pid.PositionController` hook; the rate PIDs read the
   body rates through the firmware's 2-pole 80 Hz gyro low-pass filter.

Every gain and limit is the firmware default (``platform_defaults_cf2.h``, ``pid.h``,
``position_controller_pid.c``, ``sensors_bmi088_bmp3xx.c`` of bitcraze/crazyflie-firmware;
docs/crazyflie.md lists only the attitude and rate gains): see :class:`PidOptions`.

Closed loop: the firmware holds its motor commands between two 500 Hz updates, so the baseline's
control period is that 2 ms (:data:`~crazympc.firmware.rates.CONTROL_DT`):
:class:`PidBaseline` has the step interface of :class:`~crazympc.controller.NmpcController`
(``h``, ``reset()``, ``step(x, x_ref) -> ControlStep``) and :func:`run_closed_loop
<crazympc.sim.closed_loop.run_closed_loop>` runs it as any controller (it reads ``controller.h``),
one firmware tick per step, the position loop on every fifth. Its steps are therefore 2 ms
steps: compare times, not step counts, with the NMPC. The controller sees the true state (no
estimator, as the virtual Crazyflie), and its motor forces are converted to the run's input
model (motor speed in krpm through ``f = Ct Omega^2`` of the controller's parameter set, or
thrust in N), saturated at the input bounds. The rotor lag belongs to the plant (the firmware emulation's lag is off).

Not emulated: velocity setpoints and the D-term low-pass filter (20 Hz, ``PID_*_FILT_*``), which
has no effect with the default kd = 0 on every position and velocity axis (a nonzero kd is refused).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from crazympc.controller import ControlStep, InputSource
from crazympc.dynamics import STATE, Dynamics, InputModel, quat_to_euler, rotation_matrix
from crazympc.errors import ConfigError, SolverError, checked_replace
from crazympc.firmware.commander import AxisMode, FirmwareSetpoint
from crazympc.firmware.controller_pid import Pid
from crazympc.firmware.firmware import Firmware
from crazympc.firmware.power_distribution import MOTOR_COMMAND_MAX
from crazympc.firmware.rates import ATTITUDE_RATE_HZ, CONTROL_DT, GYRO_LPF_CUTOFF_HZ, POSITION_RATE_HZ
from crazympc.setpoint import ThrustMap
from crazympc.solvers.base import plan_solution

#: Position-loop period, s (``position_controller_pid.c`` DT = 1 / POSITION_RATE, 100 Hz).
POSITION_DT = 1.0 / POSITION_RATE_HZ

#: Integral limit of every position and velocity PID (``pid.h`` DEFAULT_PID_INTEGRATION_LIMIT,
#: set by ``pidInit``; the position controller never changes it), in the PID's input unit x s.
DEFAULT_PID_INTEGRATION_LIMIT = 5000.0

#: The most 500 Hz steps the firmware may take to arm after a reboot (three supervisor updates
#: at 25 Hz take 60).
_BOOT_STEPS_MAX = 500


@dataclass(frozen=True)
class PidOptions:
    """Gains and limits of ``position_controller_pid.c``, CF2 defaults (``platform_defaults_cf2.h``).

    Gains are (kp, ki, kd, kff). Units: position PIDs give a velocity setpoint, (m/s)/m; velocity
    PIDs x and y give a pitch / roll angle, deg/(m/s); the z velocity PID gives thrust / 1000 per
    m/s (``thrustScale`` = 1000).

    Attributes:
        pos_x, pos_y: PID_POS_X_*, PID_POS_Y_* = (2, 0, 0, 0).
        pos_z: PID_POS_Z_* = (2, 0.5, 0, 0).
        vel_x, vel_y: PID_VEL_X_*, PID_VEL_Y_* = (25, 1, 0, 0).
        vel_z: PID_VEL_Z_* = (25, 15, 0, 0) (without CONFIG_CONTROLLER_PID_IMPROVED_BARO_Z_HOLD).
        vel_max: PID_POS_VEL_X/Y/Z_MAX = 1 m/s each; the position PIDs' output limit is
            ``vel_max * vel_max_overhead`` (z: ``max(vel_max_z, 0.5) * overhead``).
        vel_max_overhead: ``velMaxOverhead`` = 1.10.
        roll_max, pitch_max: PID_VEL_ROLL_MAX, PID_VEL_PITCH_MAX = 20 deg, the final clamp; the
            velocity PIDs' own output limit is ``max * rp_limit_overhead``.
        rp_limit_overhead: ``rpLimitOverhead`` = 1.10.
        thrust_base: PID_VEL_THRUST_BASE = 36000, the base motor command ("approximate throttle
            needed when in perfect hover").
        thrust_min: PID_VEL_THRUST_MIN = 20000, the least base command.
        thrust_scale: ``thrustScale`` = 1000, command per unit of the z velocity PID's output.
        integration_limit: DEFAULT_PID_INTEGRATION_LIMIT = 5000 for every PID above.
        thrust_map: Motor command -> rotor force (default: firmware >= 2025.09, 0.12 N per motor at
            65535, :class:`~crazympc.setpoint.ThrustMap`).
        gyro_lpf_cutoff: The firmware's gyro low-pass filter, Hz (GYRO_LPF_CUTOFF_FREQ = 80, 2-pole
            Butterworth); 0 = off. Needed on a plant without rotor lag: the rate PIDs' D term
            (kd = 2.5 at 500 Hz) alternates between the int16 limits on unfiltered rates.
    """

    pos_x: tuple[float, float, float, float] = (2.0, 0.0, 0.0, 0.0)
    pos_y: tuple[float, float, float, float] = (2.0, 0.0, 0.0, 0.0)
    pos_z: tuple[float, float, float, float] = (2.0, 0.5, 0.0, 0.0)
    vel_x: tuple[float, float, float, float] = (25.0, 1.0, 0.0, 0.0)
    vel_y: tuple[float, float, float, float] = (25.0, 1.0, 0.0, 0.0)
    vel_z: tuple[float, float, float, float] = (25.0, 15.0, 0.0, 0.0)
    vel_max: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vel_max_overhead: float = 1.10
    roll_max: float = 20.0
    pitch_max: float = 20.0
    rp_limit_overhead: float = 1.10
    thrust_base: float = 36000.0
    thrust_min: float = 20000.0
    thrust_scale: float = 1000.0
    integration_limit: float = DEFAULT_PID_INTEGRATION_LIMIT
    thrust_map: ThrustMap = field(default_factory=ThrustMap)
    gyro_lpf_cutoff: float = GYRO_LPF_CUTOFF_HZ

    def __post_init__(self) -> None:
        for name in ("pos_x", "pos_y", "pos_z", "vel_x", "vel_y", "vel_z"):
            gains = _numbers(getattr(self, name), 4, f"pid.{name}", "(kp, ki, kd, kff)")
            if any(g < 0 for g in gains[:3]):
                raise ConfigError(f"pid.{name} = {gains!r}: kp, ki and kd must be >= 0")
            if gains[2] != 0:
                raise ConfigError(
                    f"pid.{name} kd = {gains[2]!r}: the firmware low-pass filters the D term (20 Hz), which is not "
                    "emulated; only kd = 0 (the default of every position and velocity PID) is supported"
                )
            object.__setattr__(self, name, gains)
        vel_max = _numbers(self.vel_max, 3, "pid.vel_max", "(x, y, z) in m/s")
        if any(v <= 0 for v in vel_max):
            raise ConfigError(f"pid.vel_max = {vel_max!r} m/s must be positive")
        object.__setattr__(self, "vel_max", vel_max)
        for name in ("vel_max_overhead", "roll_max", "pitch_max", "rp_limit_overhead", "thrust_scale"):
            value = getattr(self, name)
            if not _is_number(value) or value <= 0:
                raise ConfigError(f"pid.{name} = {value!r} must be a positive finite number")
        if not _is_number(self.integration_limit) or self.integration_limit < 0:
            raise ConfigError(f"pid.integration_limit = {self.integration_limit!r} must be >= 0 (0 = none)")
        for name in ("thrust_base", "thrust_min"):
            value = getattr(self, name)
            if not _is_number(value) or not 0 <= value <= MOTOR_COMMAND_MAX:
                raise ConfigError(f"pid.{name} = {value!r} must be a motor command in 0..{MOTOR_COMMAND_MAX}")
        fc = self.gyro_lpf_cutoff
        if not _is_number(fc) or not 0 <= fc < ATTITUDE_RATE_HZ / 2:
            raise ConfigError(
                f"pid.gyro_lpf_cutoff = {fc!r} Hz must be >= 0 (0 = off) and below {ATTITUDE_RATE_HZ / 2:g} Hz"
            )
        if not isinstance(self.thrust_map, ThrustMap):
            raise ConfigError(f"pid.thrust_map must be a ThrustMap, got {type(self.thrust_map).__name__}")

    def with_values(self, **changes: object) -> PidOptions:
        """A copy with some fields changed (validated).

        Raises:
            ConfigError: unknown field or invalid value.
        """
        return checked_replace(self, "pid option", **changes)


def _is_number(value: object) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def _numbers(value: object, n: int, name: str, what: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ConfigError(f"{name} = {value!r} must be {n} numbers {what}") from None
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{name} = {value!r} must be {n} finite numbers {what}")
    return out


class PositionPid:
    """``position_controller_pid.c``: position PID -> velocity PID -> roll, pitch and base thrust.

    Implements :class:`~crazympc.firmware.controller_pid.PositionController`; the firmware calls
    :meth:`update` at 100 Hz while a position setpoint is active.

    Args:
        options: Gains and limits (firmware defaults).

    Attributes:
        velocity_setpoint: The last velocity setpoint (x, y body-yaw-aligned; z world), m/s.
        attitude_setpoint: The last (roll, pitch) target, deg, pitch in the firmware's legacy
            sign (positive = nose up).
        thrust: The last base thrust command.
    """

    def __init__(self, options: PidOptions | None = None):
        o = self.options = options or PidOptions()
        lim = o.integration_limit

        def pid(gains: tuple[float, ...], output_limit: float) -> Pid:
            kp, ki, kd, kff = gains
            return Pid((kp, ki, kd, kff, lim), POSITION_DT, output_limit)

        vmax = o.vel_max
        self._x = pid(o.pos_x, vmax[0] * o.vel_max_overhead)
        self._y = pid(o.pos_y, vmax[1] * o.vel_max_overhead)
        self._z = pid(o.pos_z, max(vmax[2], 0.5) * o.vel_max_overhead)  # "the ROS landing detector ..."
        self._vx = pid(o.vel_x, o.pitch_max * o.rp_limit_overhead)
        self._vy = pid(o.vel_y, o.roll_max * o.rp_limit_overhead)
        self._vz = pid(o.vel_z, MOTOR_COMMAND_MAX / 2 / o.thrust_scale)  # "the maximum thrust range"
        self.velocity_setpoint = np.zeros(3)
        self.attitude_setpoint = (0.0, 0.0)
        self.thrust = 0.0

    def reset(self, position: np.ndarray) -> None:
        """``positionControllerResetAllPID(x, y, z)``: position PIDs from ``position`` (m), velocity from 0."""
        self._x.reset(float(position[0]))
        self._y.reset(float(position[1]))
        self._z.reset(float(position[2]))
        for axis in (self._vx, self._vy, self._vz):
            axis.reset(0.0)

    def update(
        self, setpoint: FirmwareSetpoint, position: np.ndarray, velocity: np.ndarray, yaw_deg: float
    ) -> tuple[float, float, float]:
        """``positionController`` + ``velocityController`` for one 100 Hz tick.

        Args:
            setpoint: Position setpoint (m, world) with its axis modes.
            position: Estimated position (3,), m, world.
            velocity: Estimated velocity (3,), m/s, world.
            yaw_deg: Estimated yaw, deg.

        Returns:
            (roll deg, pitch deg legacy sign, base thrust command).
        """
        o = self.options
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        spx, spy, spz = setpoint.position
        vsp = np.zeros(3)  # velocity setpoints are not emulated: a non-position axis asks for 0
        if setpoint.mode_x is AxisMode.ABS:
            vsp[0] = self._x.update(spx * c + spy * s, position[0] * c + position[1] * s)
        if setpoint.mode_y is AxisMode.ABS:
            vsp[1] = self._y.update(-spx * s + spy * c, -position[0] * s + position[1] * c)
        if setpoint.mode_z is AxisMode.ABS:
            vsp[2] = self._z.update(spz, position[2])
        body_vx = velocity[0] * c + velocity[1] * s
        body_vy = -velocity[0] * s + velocity[1] * c
        pitch = -self._vx.update(vsp[0], body_vx)
        roll = -self._vy.update(vsp[1], body_vy)
        roll = min(o.roll_max, max(-o.roll_max, roll))
        pitch = min(o.pitch_max, max(-o.pitch_max, pitch))
        thrust = self._vz.update(vsp[2], velocity[2]) * o.thrust_scale + o.thrust_base
        thrust = min(float(MOTOR_COMMAND_MAX), max(o.thrust_min, thrust, 0.0))
        self.velocity_setpoint = vsp
        self.attitude_setpoint = (roll, pitch)
        self.thrust = thrust
        return roll, pitch, thrust


class PidBaseline:
    """The firmware's PID position control as a controller of the closed loop (2 ms steps).

    Each :meth:`step` sends the reference position and yaw as a position setpoint, advances the
    emulated firmware by one 500 Hz tick on the measured state and returns the motor input for the
    next 2 ms. The firmware is rebooted and armed by :meth:`reset` (and at construction), so each
    run starts as a vehicle that was just switched on.

    Args:
        dynamics: The controller's dynamics: its input model and parameters turn the firmware's
            rotor forces into inputs, and its bounds saturate them.
        options: Position-controller gains and limits and the thrust map.
    """

    name = "firmware-pid"

    def __init__(self, dynamics: Dynamics, options: PidOptions | None = None):
        self.dynamics = dynamics
        self.options = options or PidOptions()
        self.position_pid = PositionPid(self.options)
        # The rotor lag, if any, is the plant's business: the firmware hands over its commanded forces.
        self.firmware = Firmware(
            self.options.thrust_map,
            motor_time_constant=0.0,
            position_controller=self.position_pid,
            gyro_lpf_cutoff=self.options.gyro_lpf_cutoff,
        )
        self.reset()

    @property
    def h(self) -> float:
        """Control period, s: one firmware attitude tick (2 ms)."""
        return CONTROL_DT

    def reset(self) -> None:
        """Reboot the firmware and wait (without flying) until the supervisor allows the motors.

        Raises:
            SolverError: the emulated supervisor never arms (it always does, in 60 ticks).
        """
        fw = self.firmware
        fw.reboot()
        for _ in range(_BOOT_STEPS_MAX):
            if fw.motors_allowed:
                return
            fw.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        raise SolverError(f"the emulated firmware did not arm within {_BOOT_STEPS_MAX} ticks")

    def step(self, x: np.ndarray, x_ref: np.ndarray) -> ControlStep:
        """One firmware tick for the measured state ``x`` (13,) and the reference ``x_ref`` (13,).

        Only the reference's position and yaw are used (a position setpoint carries nothing else).

        Raises:
            ConfigError: a wrongly shaped or non-finite state or reference.
        """
        t0 = time.perf_counter()
        x = _state(x, "state")
        x_ref = _state(x_ref, "reference state")
        q = x[STATE.q]
        attitude = tuple(math.degrees(a) for a in quat_to_euler(q))
        gyro = tuple(math.degrees(w) for w in x[STATE.w])
        velocity = rotation_matrix(q) @ x[STATE.v]
        yaw_ref = math.degrees(quat_to_euler(x_ref[STATE.q])[2])
        fw = self.firmware
        fw.handle_position_setpoint(*(float(v) for v in x_ref[STATE.p]), yaw_ref)
        forces = fw.step(attitude, gyro, x[STATE.p], velocity)  # type: ignore[arg-type]
        u = self.input_of(forces)
        t = time.perf_counter() - t0
        sol = plan_solution(
            x=x[None, :].copy(),
            u=u[None, :].copy(),
            success=True,
            status="firmware_pid",
            iterations=0,
            t_solver=t,
            t_wall=t,
            max_violation=float("nan"),
        )
        return ControlStep(u, InputSource.SOLUTION, sol, 1, t, t)  # type: ignore[arg-type]

    def input_of(self, forces: np.ndarray) -> np.ndarray:
        """Inputs (4,) of the dynamics' input model for rotor forces (4,) N, saturated at its bounds."""
        dyn = self.dynamics
        f = np.maximum(np.asarray(forces, dtype=float), 0.0)
        if dyn.input_model is InputModel.MOTOR_SPEED_KRPM:
            u = np.sqrt(f / dyn.params.thrust_coefficient)
        else:
            u = f
        return np.clip(u, dyn.u_min, dyn.u_max)


def _state(x: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.shape != (STATE.size,) or not np.isfinite(arr).all():
        raise ConfigError(f"{what} must be {STATE.size} finite numbers, got shape {arr.shape}: {arr.ravel().tolist()}")
    return arr
