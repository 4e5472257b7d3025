"""From an NMPC plan to the setpoint of ``cf.commander.send_setpoint``: the seed's Algorithm 2, corrected.

Pure functions and frozen dataclasses; nothing here talks to a radio.

The seed report's Algorithm 2 converts the *measured* state to roll, pitch and yaw rate, ignores
cflib's and the firmware's sign conventions and has no thrust mapping (docs/model.md, erratum 11).
Here (facts from cflib 0.1.34 ``commander.py`` and the firmware's
``crtp_commander_rpyt.c``):

* **Attitude from the plan**, at a look-ahead time (default 0.2 s, see :class:`SetpointOptions`):
  the firmware's attitude PID needs time to follow a new angle, so the angle sent is the one the plan
  wants a little later. ZYX Euler angles of the planned quaternion.
* **Signs as the caller of** ``send_setpoint(roll, pitch, yawrate, thrust)`` **sees them**: roll in
  degrees, positive drops the right side (accelerates toward -y); pitch in degrees, positive = nose down
  = accelerates toward +x (cflib negates pitch on the wire itself, so it is *not* negated here); the
  firmware inverts the legacy yaw-rate input, so a counter-clockwise (positive, z-up) Euler yaw rate
  psi_dot is sent as ``yawrate = -degrees(psi_dot)``. crazympc's ZYX roll and pitch
  (:func:`crazympc.dynamics.quat_to_euler`) already have the caller's signs.
* **Yaw rate from the plan**: psi_dot = (sin(phi) wy + cos(phi) wz) / cos(theta) of the planned body
  rates at the look-ahead time, not of the measured state.
* **Thrust from the planned motor speeds**: total force T = Ct * sum(Omega_i^2) (or the sum of the
  rotor forces for the thrust input model), through a named :class:`ThrustMap` to the unitless base
  command, clamped to the firmware's [1000, 60000] (below 1000 the firmware sets 0; 0 stays 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from crazympc.dynamics import STATE, Dynamics, InputModel, euler_to_quat, quat_to_euler
from crazympc.errors import ConfigError

#: The firmware treats a thrust below this as 0 (docs/crazyflie.md; ``crtp_commander_rpyt.c`` MIN_THRUST).
THRUST_COMMAND_MIN = 1000
#: The firmware clamps the thrust at this (docs/crazyflie.md; ``crtp_commander_rpyt.c`` MAX_THRUST).
THRUST_COMMAND_MAX = 60000
#: Full scale of the 16-bit motor command.
COMMAND_FULL_SCALE = 65535
#: Firmware >= 2025.09 per-motor force at full command, N (docs/crazyflie.md; 0.1125 N in 2025.09 itself,
#: 0.18 N with the thrust-upgrade kit).
FW_2025_09_THRUST_MAX = 0.12
#: Firmware <= 2025.02 total force per full-scale command (65536), N (docs/crazyflie.md, linearised fit).
FW_2025_02_FULL_SCALE_TOTAL = 0.589
_FW_2025_02_FULL_SCALE = 65536.0
STANDARD_GRAVITY = 9.81


class ThrustMapPreset(StrEnum):
    """Named maps from a thrust command to rotor force (docs/crazyflie.md, "Thrust command <-> newtons")."""

    #: Firmware >= 2025.09 (battery-compensated, default on): per motor F = THRUST_MAX * cmd / 65535.
    FW_2025_09 = "fw_2025_09"
    #: Firmware <= 2025.02: total F ~= 0.589 N * cmd / 65536, a quarter per motor.
    FW_2025_02 = "fw_2025_02"
    #: Measured per vehicle, linear: ``hover_command`` holds ``weight``, ``cmd = hover_command * T / weight``.
    CALIBRATED = "calibrated"


@dataclass(frozen=True)
class ThrustMap:
    """The linear map between a thrust command (0..65535) and rotor force.

    One map serves both sides of the radio: the ground station turns a planned total force into the
    base command it sends (:meth:`command`, :meth:`force`), the emulated firmware turns its four
    motor commands into rotor forces (:meth:`motor_force`).

    Attributes:
        preset: Which formula.
        thrust_max: ``fw_2025_09``: force of ONE motor at command 65535, N.
        full_scale_total: ``fw_2025_02``: total force of four motors at command 65536, N.
        hover_command: ``calibrated``: the base command that holds ``weight`` in hover (measured by
            :func:`crazympc.crazyflie.calibration.calibrate`).
        weight: ``calibrated``: the weight that ``hover_command`` holds, N (for the flight path the
            model's ``m g``, whatever the true mass is: :meth:`calibrated`).

    Raises:
        ConfigError: an unknown preset, a non-positive or non-finite value, or ``calibrated``
            without a hover command in [1000, 60000] and a weight.
    """

    preset: ThrustMapPreset = ThrustMapPreset.FW_2025_09
    thrust_max: float = FW_2025_09_THRUST_MAX
    full_scale_total: float = FW_2025_02_FULL_SCALE_TOTAL
    hover_command: float | None = None
    weight: float | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "preset", ThrustMapPreset(self.preset))
        except ValueError:
            raise ConfigError(
                f"thrust_map.preset = {self.preset!r} is unknown; allowed: {[p.value for p in ThrustMapPreset]}"
            ) from None
        for name in ("thrust_max", "full_scale_total"):
            _positive(getattr(self, name), f"thrust_map.{name}")
        if self.preset is ThrustMapPreset.CALIBRATED and (self.hover_command is None or self.weight is None):
            raise ConfigError(
                "thrust map preset 'calibrated' needs hover_command and weight (run `crazympc calibrate` first)"
            )
        if self.hover_command is not None:
            _positive(self.hover_command, "thrust_map.hover_command")
            if not THRUST_COMMAND_MIN <= self.hover_command <= THRUST_COMMAND_MAX:
                raise ConfigError(
                    f"thrust_map.hover_command = {self.hover_command!r} must be in "
                    f"[{THRUST_COMMAND_MIN}, {THRUST_COMMAND_MAX}]: the firmware cannot hold a vehicle otherwise"
                )
        if self.weight is not None:
            _positive(self.weight, "thrust_map.weight")

    @classmethod
    def calibrated(cls, hover_command: float, mass: float, gravity: float = STANDARD_GRAVITY) -> ThrustMap:
        """The ``calibrated`` map in which ``hover_command`` holds the weight ``mass * gravity`` (kg, m/s^2).

        Raises:
            ConfigError: a non-positive mass or gravity, or an invalid hover command.
        """
        _positive(mass, "thrust_map.mass")
        _positive(gravity, "thrust_map.gravity")
        return cls(ThrustMapPreset.CALIBRATED, hover_command=hover_command, weight=mass * gravity)

    @property
    def newtons_per_command(self) -> float:
        """Total force of four equal motors per unit of command, N (every preset is linear)."""
        if self.preset is ThrustMapPreset.FW_2025_09:
            return 4.0 * self.thrust_max / COMMAND_FULL_SCALE
        if self.preset is ThrustMapPreset.FW_2025_02:
            return self.full_scale_total / _FW_2025_02_FULL_SCALE
        assert self.hover_command is not None and self.weight is not None  # checked in __post_init__
        return self.weight / self.hover_command

    def raw_command(self, total_force: float) -> float:
        """The unclamped, unrounded base command whose four equal motors give ``total_force`` N."""
        return float(total_force) / self.newtons_per_command

    def command(self, total_force: float) -> int:
        """The base thrust command (int) for a total force in N, as ``send_setpoint`` takes it.

        A force <= 0 gives 0 (motors off); any positive force at least 1000 (the firmware's minimum,
        below which it would stop the motors) and at most 60000 (its clamp).

        Raises:
            ConfigError: a non-finite force.
        """
        f = float(total_force)
        if not math.isfinite(f):
            raise ConfigError(f"thrust force must be finite, got {total_force!r}")
        if f <= 0.0:
            return 0
        return int(min(THRUST_COMMAND_MAX, max(THRUST_COMMAND_MIN, round(self.raw_command(f)))))

    def force(self, command: int | float) -> float:
        """The inverse map: the total force in N the firmware produces for a base command.

        The firmware treats commands below 1000 as 0 and clamps at 60000 (docs/crazyflie.md).

        Raises:
            ConfigError: a command outside 0..65535 or not finite.
        """
        c = float(command)
        if not math.isfinite(c) or not 0.0 <= c <= COMMAND_FULL_SCALE:
            raise ConfigError(f"thrust command must be in 0..{COMMAND_FULL_SCALE}, got {command!r}")
        if c < THRUST_COMMAND_MIN:
            return 0.0
        return min(c, THRUST_COMMAND_MAX) * self.newtons_per_command

    def motor_force(self, motor_command: np.ndarray | float) -> np.ndarray:
        """Force of each motor, N, for motor command(s) after the mixer, clipped to 0..65535 first."""
        cmd = np.clip(np.asarray(motor_command, dtype=float), 0.0, COMMAND_FULL_SCALE)
        return cmd * (self.newtons_per_command / 4.0)

    @property
    def max_force(self) -> float:
        """Total force at the firmware's clamp 60000, N."""
        return THRUST_COMMAND_MAX * self.newtons_per_command

    def hover_command_for(self, mass: float, gravity: float = STANDARD_GRAVITY) -> float:
        """The (unclamped) base command this map predicts holds a vehicle of ``mass`` kg."""
        return self.raw_command(mass * gravity)

    def describe(self) -> str:
        """One line naming the preset and its constant."""
        if self.preset is ThrustMapPreset.FW_2025_09:
            return f"fw_2025_09 (THRUST_MAX {self.thrust_max:g} N per motor)"
        if self.preset is ThrustMapPreset.FW_2025_02:
            return f"fw_2025_02 ({self.full_scale_total:g} N total at full scale)"
        return f"calibrated (hover command {self.hover_command:.0f} for {self.weight:g} N)"


def _positive(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} = {value!r} must be a positive finite number")


@dataclass(frozen=True)
class RpytSetpoint:
    """One ``cf.commander.send_setpoint(roll, pitch, yawrate, thrust)`` call, in the caller's convention.

    Attributes:
        roll_deg: deg, positive drops the right side (accelerates toward -y).
        pitch_deg: deg, positive = nose down (accelerates toward +x); cflib negates it on the wire.
        yawrate_deg_s: deg/s as passed to cflib: ``-degrees(psi_dot)`` for a CCW rate psi_dot.
        thrust: Base thrust command 0..65535 (0, or 1000..60000 from :meth:`ThrustMap.command`).
    """

    roll_deg: float
    pitch_deg: float
    yawrate_deg_s: float
    thrust: int

    def __post_init__(self) -> None:
        for name in ("roll_deg", "pitch_deg", "yawrate_deg_s"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"setpoint {name} must be finite, got {getattr(self, name)!r}")
        t = self.thrust
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t <= COMMAND_FULL_SCALE:
            raise ConfigError(f"setpoint thrust must be an integer 0..{COMMAND_FULL_SCALE}, got {t!r}")
        object.__setattr__(self, "thrust", int(t))

    @classmethod
    def zero(cls) -> RpytSetpoint:
        """The all-zero setpoint: unlocks the thrust at start, stops the motors at the end."""
        return cls(0.0, 0.0, 0.0, 0)

    def cflib_args(self) -> tuple[float, float, float, int]:
        """``(roll, pitch, yawrate, thrust)`` for ``cf.commander.send_setpoint``."""
        return (float(self.roll_deg), float(self.pitch_deg), float(self.yawrate_deg_s), int(self.thrust))

    def to_dict(self) -> dict[str, float | int]:
        return {
            "roll_deg": self.roll_deg,
            "pitch_deg": self.pitch_deg,
            "yawrate_deg_s": self.yawrate_deg_s,
            "thrust": self.thrust,
        }


@dataclass(frozen=True)
class SetpointOptions:
    """How a plan becomes a setpoint.

    Attributes:
        attitude_lookahead_s: The planned attitude and yaw rate are taken this long after the plan's
            start (interpolated between nodes). ``None``: one node ahead (the controller's h). The
            default 0.2 s is measured: the firmware's attitude loop (angle kp 6, ki 3) follows a new
            angle with a lag of about 0.2 s. In a bare loop (fair-preset dms at 20 Hz, IPOPT, the
            virtual Crazyflie's firmware and physics, no delay) the plan's next node (0.05 s)
            overshoots and leaves the box, 0.1 s still fails, 0.2 s reaches (-0.5, 0.5, 0.5) in 1.1 s
            and holds, 0.3 s in 1.3 s.
        thrust_lookahead_s: The planned input is taken this long after the plan's start (0: the first
            input, piecewise constant over the interval).
        thrust_window_s: The collective thrust is the mean total force of the plan over this window
            from the look-ahead on (0: the instantaneous input). The NMPC rotates the body with
            motor-speed differences that briefly drop the collective; the firmware rotates it with its
            own mixer, so the collective sent should be the plan's average, not its torque pulses.
            0.1 s held best against the virtual Crazyflie with solve latencies of 0-120 ms (0 failed
            to hold at 120 ms, 0.2 s biased the height by +0.1 m at 120 ms).
        max_tilt_deg: Roll and pitch are clipped to +/- this, deg.
        max_yaw_rate_deg_s: The yaw rate is clipped to +/- this, deg/s.
    """

    attitude_lookahead_s: float | None = 0.2
    thrust_lookahead_s: float = 0.0
    thrust_window_s: float = 0.1
    max_tilt_deg: float = 25.0
    max_yaw_rate_deg_s: float = 180.0

    def __post_init__(self) -> None:
        if self.attitude_lookahead_s is not None:
            _non_negative(self.attitude_lookahead_s, "setpoint.attitude_lookahead_s")
        _non_negative(self.thrust_lookahead_s, "setpoint.thrust_lookahead_s")
        _non_negative(self.thrust_window_s, "setpoint.thrust_window_s")
        _positive(self.max_tilt_deg, "setpoint.max_tilt_deg")
        if self.max_tilt_deg >= 90:
            raise ConfigError(f"setpoint.max_tilt_deg = {self.max_tilt_deg!r} must be below 90")
        _positive(self.max_yaw_rate_deg_s, "setpoint.max_yaw_rate_deg_s")

    def attitude_time(self, h: float) -> float:
        """The attitude look-ahead in s for a controller period ``h``."""
        return h if self.attitude_lookahead_s is None else self.attitude_lookahead_s


def _non_negative(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ConfigError(f"{name} = {value!r} must be a finite number >= 0")


# ---- the plan as functions of time ---------------------------------------------------------------


def sample_states(x_nodes: np.ndarray, h: float, t: float) -> np.ndarray:
    """The planned state (13,) at time ``t`` s after node 0: linear between nodes, quaternion normalised.

    ``t`` is clipped to [0, N h].
    """
    x = np.asarray(x_nodes, dtype=float)
    n = x.shape[0] - 1
    s = min(max(float(t) / h, 0.0), float(n))
    k = min(math.floor(s), max(n - 1, 0))
    a = s - k if n > 0 else 0.0
    out = x[k] if n == 0 else (1.0 - a) * x[k] + a * x[k + 1]
    out = np.array(out, dtype=float)
    q = out[STATE.q]
    norm = float(np.linalg.norm(q))
    if norm > 0:  # NaN stays NaN
        out[STATE.q] = q / norm
    return out


def sample_inputs(u_nodes: np.ndarray, h: float, t: float) -> np.ndarray:
    """The planned input (4,) at time ``t`` s: piecewise constant, the last one after the horizon."""
    u = np.asarray(u_nodes, dtype=float)
    k = min(max(math.floor(float(t) / h + 1e-9), 0), u.shape[0] - 1)
    return u[k].copy()


def euler_rates(q: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angle rates (phi_dot, theta_dot, psi_dot), rad/s, of body rates ``w`` at attitude ``q``.

    phi_dot = wx + tan(theta)(sin(phi) wy + cos(phi) wz); theta_dot = cos(phi) wy - sin(phi) wz;
    psi_dot = (sin(phi) wy + cos(phi) wz) / cos(theta). Singular at theta = +/-90 deg (cos clipped).
    """
    phi, theta, _ = quat_to_euler(q)
    wx, wy, wz = (float(v) for v in w)
    c_th = math.cos(theta)
    c_th = math.copysign(max(abs(c_th), 1e-6), c_th)
    sp, cp = math.sin(phi), math.cos(phi)
    return (
        wx + math.tan(theta) * (sp * wy + cp * wz),
        cp * wy - sp * wz,
        (sp * wy + cp * wz) / c_th,
    )


def total_thrust(u: np.ndarray, dynamics: Dynamics) -> float:
    """Total rotor force of an input (4,), N: Ct * sum(Omega^2) for motor speeds in krpm, sum(u) for
    rotor thrusts in N (negative inputs count as 0)."""
    arr = np.maximum(np.asarray(u, dtype=float), 0.0)
    if dynamics.input_model is InputModel.MOTOR_SPEED_KRPM:
        return float(dynamics.params.thrust_coefficient * np.sum(arr**2))
    return float(np.sum(arr))


def _total_thrusts(u: np.ndarray, dynamics: Dynamics) -> np.ndarray:
    """:func:`total_thrust` of every row of ``u`` (n, 4) at once (the same sums, row by row)."""
    arr = np.maximum(u, 0.0)
    if dynamics.input_model is InputModel.MOTOR_SPEED_KRPM:
        return dynamics.params.thrust_coefficient * np.sum(arr**2, axis=1)
    return np.sum(arr, axis=1)


def mean_thrust(u_nodes: np.ndarray, h: float, t: float, window: float, dynamics: Dynamics) -> float:
    """Time average of the plan's total rotor force over [t, t + window], N (inputs piecewise constant)."""
    u = np.asarray(u_nodes, dtype=float)
    forces = _total_thrusts(u, dynamics)
    edges = h * np.arange(len(u) + 1)
    edges[-1] = math.inf  # the last input continues
    a, b = float(t), float(t) + float(window)
    overlap = np.clip(np.minimum(edges[1:], b) - np.maximum(edges[:-1], a), 0.0, None)
    return float(np.sum(forces * overlap) / window)


def inputs_for_thrust(total_force: float, dynamics: Dynamics) -> np.ndarray:
    """Four equal inputs (4,) whose total rotor force is ``total_force`` N (0 for a force <= 0)."""
    per_motor = max(float(total_force), 0.0) / 4.0
    if dynamics.input_model is InputModel.MOTOR_SPEED_KRPM:
        return np.full(4, math.sqrt(per_motor / dynamics.params.thrust_coefficient))
    return np.full(4, per_motor)


# ---- the conversion ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanSetpoint:
    """A setpoint and what it was made of (for the flight log).

    Attributes:
        setpoint: What to send.
        total_force: The planned total rotor force, N (before any thrust correction).
        commanded_force: The force the thrust map was asked for (planned force times the correction), N.
        attitude_state: The planned state the attitude and yaw rate were read from (13,).
        psi_dot: Planned Euler yaw rate, rad/s.
    """

    setpoint: RpytSetpoint
    total_force: float
    commanded_force: float
    attitude_state: np.ndarray
    psi_dot: float


def attitude_setpoint(
    roll: float,
    pitch: float,
    psi_dot: float,
    total_force: float,
    thrust_map: ThrustMap,
    options: SetpointOptions | None = None,
) -> RpytSetpoint:
    """A setpoint from right-handed ZYX roll and pitch (rad), a CCW Euler yaw rate (rad/s) and a total
    force (N), with the signs and thrust map of ``send_setpoint`` and the options' clips."""
    opts = options or SetpointOptions()
    tilt = opts.max_tilt_deg
    yaw_lim = opts.max_yaw_rate_deg_s
    return RpytSetpoint(
        roll_deg=float(np.clip(math.degrees(roll), -tilt, tilt)),
        pitch_deg=float(np.clip(math.degrees(pitch), -tilt, tilt)),  # cflib negates it on the wire
        yawrate_deg_s=float(np.clip(-math.degrees(psi_dot), -yaw_lim, yaw_lim)),  # the firmware inverts it
        thrust=thrust_map.command(total_force),
    )


def plan_to_setpoint(
    x_plan: np.ndarray,
    u_plan: np.ndarray,
    h: float,
    dynamics: Dynamics,
    thrust_map: ThrustMap,
    options: SetpointOptions | None = None,
    t: float = 0.0,
    thrust_scale: float = 1.0,
) -> PlanSetpoint:
    """The setpoint for time ``t`` s after the start of a plan (the corrected Algorithm 2).

    Args:
        x_plan: Planned node states (N+1, 13), or an augmented model's (N+1, 13 + motors + disturbance):
            the attitude and yaw rate are read from the first 13 (the vehicle's).
        u_plan: Planned inputs (N, 4) in the dynamics' input unit. With modelled motor lag these are the
            motor commands, and the thrust comes from them, not from the plan's lagged motor states: the
            firmware receives a command and its motors lag behind it physically, as the model's do.
        h: Node spacing of the plan, s.
        dynamics: The controller's dynamics (thrust coefficient and input model).
        thrust_map: Force -> base command.
        options: Look-ahead and clips.
        t: Time since node 0, s (a plan reused after a failed or late solve is sampled later).
        thrust_scale: Multiplies the planned force before the map (the online thrust correction).

    Raises:
        ConfigError: a non-finite plan.
    """
    opts = options or SetpointOptions()
    x = np.asarray(x_plan, dtype=float)
    u = np.asarray(u_plan, dtype=float)
    if x.ndim != 2 or x.shape[1] < STATE.size or u.ndim != 2 or u.shape[1] != 4 or x.shape[0] != u.shape[0] + 1:
        raise ConfigError(
            f"plan must be states (N+1, 13) (or more: an augmented model's) and inputs (N, 4), "
            f"got {x.shape} and {u.shape}"
        )
    x = x[:, : STATE.size]  # the vehicle's states; an augmented plan's motor and disturbance states follow
    if not (np.isfinite(x).all() and np.isfinite(u).all()):
        raise ConfigError("plan is not finite: it must never be sent")
    x_att = sample_states(x, h, t + opts.attitude_time(h))
    t_u = t + opts.thrust_lookahead_s
    u_now = sample_inputs(u, h, t_u)
    roll, pitch, _ = quat_to_euler(x_att[STATE.q])
    _, _, psi_dot = euler_rates(x_att[STATE.q], x_att[STATE.w])
    force = (
        mean_thrust(u, h, t_u, opts.thrust_window_s, dynamics)
        if opts.thrust_window_s > 0
        else total_thrust(u_now, dynamics)
    )
    commanded = force * float(thrust_scale)
    sp = attitude_setpoint(roll, pitch, psi_dot, commanded, thrust_map, opts)
    return PlanSetpoint(sp, force, commanded, x_att, psi_dot)


def setpoint_attitude(setpoint: RpytSetpoint, yaw: float = 0.0) -> np.ndarray:
    """The inverse of the attitude part: the quaternion (4,) a setpoint asks for at heading ``yaw`` rad."""
    return euler_to_quat(math.radians(setpoint.roll_deg), math.radians(setpoint.pitch_deg), yaw)


def setpoint_yaw_rate(setpoint: RpytSetpoint) -> float:
    """The inverse of the yaw-rate sign: the CCW Euler yaw rate psi_dot, rad/s, a setpoint asks for."""
    return -math.radians(setpoint.yawrate_deg_s)
