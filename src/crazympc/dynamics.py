"""THE one definition of the Crazyflie's continuous-time dynamics, x_dot = f(x, u).

Every transcription, the plant and the virtual Crazyflie call the CasADi function built here.

Frames (Bitcraze): body x forward, y left, z up; world z up. State (13):

======  =====  ==================================================  ======
name    index  meaning                                             unit
======  =====  ==================================================  ======
p       0:3    position in the world frame                         m
q       3:7    unit quaternion (qw, qx, qy, qz), body -> world       -
v       7:10   linear velocity in the BODY frame                   m/s
w       10:13  body angular rates                                  rad/s
======  =====  ==================================================  ======

Motors (Bitcraze numbering, seen from above): M1 front-right CCW, M2 back-right CW, M3 back-left
CCW, M4 front-left CW. Rotor i produces thrust f_i along body z and yaw reaction torque
-/+ (Cd/Ct) f_i (a CCW rotor twists the body clockwise). Input parametrisations
(:class:`InputModel`): motor speeds in krpm (f_i = Ct Omega_i^2, the seed report's choice) or rotor
thrusts in N (f_i = u_i, better conditioned).
"""

from __future__ import annotations

import math
from enum import StrEnum

import casadi as ca
import numpy as np

from crazympc.errors import ConfigError
from crazympc.params import QuadParams


class InputModel(StrEnum):
    """How the four inputs map to rotor forces."""

    MOTOR_SPEED_KRPM = "motor_speed_krpm"
    MOTOR_THRUST_N = "motor_thrust_n"


class StateLayout:
    """Named slices of the 13-state vector (read-only class constants)."""

    p = slice(0, 3)
    q = slice(3, 7)
    v = slice(7, 10)
    w = slice(10, 13)
    size = 13

    #: Per-index names, for tables and CSV headers.
    names: tuple[str, ...] = ("px", "py", "pz", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz")


STATE = StateLayout()

#: Signs of each rotor's force in the body torques (rows: tau_x, tau_y, tau_z; columns M1..M4).
#: tau_x = l (-f1 - f2 + f3 + f4); tau_y = l (-f1 + f2 + f3 - f4); tau_z = (Cd/Ct)(-f1 + f2 - f3 + f4).
MIXER_SIGNS = np.array([[-1.0, -1.0, 1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1.0, 1.0, -1.0, 1.0]])


def quat_rotation(q: ca.SX | np.ndarray) -> ca.SX:
    """Rotation matrix R(q) (body -> world) of a scalar-first quaternion (CasADi or numpy)."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (qy**2 + qz**2), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
        ca.horzcat(2 * (qx * qy + qw * qz), 1 - 2 * (qx**2 + qz**2), 2 * (qy * qz - qw * qx)),
        ca.horzcat(2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx**2 + qy**2)),
    )


def quat_rate(q: ca.SX, w: ca.SX) -> ca.SX:
    """q_dot = 1/2 q (x) (0, w): the four quaternion rows (the seed's Eq. 4 prints three)."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    wx, wy, wz = w[0], w[1], w[2]
    return 0.5 * ca.vertcat(
        -qx * wx - qy * wy - qz * wz,
        qw * wx + qy * wz - qz * wy,
        qw * wy - qx * wz + qz * wx,
        qw * wz + qx * wy - qy * wx,
    )


class Dynamics:
    """The Crazyflie rigid-body dynamics for one parameter set and input parametrisation.

    The state is the 13 of :data:`STATE`, optionally followed by two augmentations for the
    prediction model (never for the plant):

    * ``motor_tau`` (s): first-order motor dynamics. Four more states, the motors' actual inputs
      (in the input model's unit), which follow the commanded input u with ``m_dot = (u - m) / tau``;
      the rotor forces come from m, not from u. Measured rotor lags are 0.07-0.15 s (model.md).
    * ``disturbance``: three more states, a constant world-frame acceleration d (m/s^2) added to
      the translational dynamics (``d_dot = 0``): the offset-free formulation, with d estimated from
      the measured motion (:mod:`crazympc.estimation`). A thrust-coefficient or mass error shows up
      as d_z, a steady wind or a tilt bias as d_x, d_y.

    Attributes:
        params: The parameter set.
        input_model: How the inputs map to rotor forces.
        f: ``casadi.Function('f', [x, u], [xdot])`` with named ports ``x`` (nx), ``u`` (4) -> ``xdot``.
        rotor_forces: ``casadi.Function('rotor_forces', [u], [f])``, the four rotor forces in N.
        nx, nu: State and input sizes (nx = 13, 17, 16 or 20).
        motor_tau: The modelled motor time constant, s (None: motors follow at once).
        disturbance: Whether the state carries the disturbance acceleration.
        u_min, u_max: Physical input bounds (4,), in the input model's unit.
    """

    nu = 4

    def __init__(
        self,
        params: QuadParams,
        input_model: InputModel | str = InputModel.MOTOR_SPEED_KRPM,
        motor_tau: float | None = None,
        disturbance: bool = False,
    ):
        self.params = params
        self.input_model = InputModel(input_model)
        tau_ok = isinstance(motor_tau, (int, float)) and math.isfinite(motor_tau) and motor_tau > 0
        if motor_tau is not None and not tau_ok:
            raise ConfigError(f"prediction.motor_tau must be a positive time constant in s, got {motor_tau!r}")
        self.motor_tau = None if motor_tau is None else float(motor_tau)
        self.disturbance = bool(disturbance)
        self.nx = STATE.size + (4 if self.motor_tau else 0) + (3 if self.disturbance else 0)
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        self.rotor_forces = ca.Function("rotor_forces", [u], [self._forces(u)], ["u"], ["f"])
        rotor_input = x[self.motor_slice] if self.motor_tau else u
        xdot = self._xdot(x[: STATE.size], self._forces(rotor_input))
        if self.disturbance:
            d = x[self.disturbance_slice]
            a_body = ca.mtimes(quat_rotation(x[STATE.q]).T, d)
            xdot = xdot + ca.vertcat(ca.DM.zeros(STATE.v.start), a_body, ca.DM.zeros(3))
        if self.motor_tau:
            xdot = ca.vertcat(xdot, (u - x[self.motor_slice]) / self.motor_tau)
        if self.disturbance:
            xdot = ca.vertcat(xdot, ca.DM.zeros(3))
        self.f = ca.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"])
        if self.input_model is InputModel.MOTOR_SPEED_KRPM:
            self.u_min, self.u_max = np.zeros(4), np.full(4, params.max_motor_speed)
            self.input_unit = "krpm"
        else:
            self.u_min, self.u_max = np.zeros(4), np.full(4, params.max_thrust_per_motor)
            self.input_unit = "N"

    def _forces(self, u: ca.SX) -> ca.SX:
        if self.input_model is InputModel.MOTOR_SPEED_KRPM:
            return self.params.thrust_coefficient * u**2
        return u

    def _xdot(self, x: ca.SX, forces: ca.SX) -> ca.SX:
        prm = self.params
        q, v, w = x[STATE.q], x[STATE.v], x[STATE.w]
        J = np.diag([prm.inertia_xx, prm.inertia_yy, prm.inertia_zz])
        torque_arms = np.diag([prm.arm_length, prm.arm_length, prm.torque_to_thrust]) @ MIXER_SIGNS
        tau = ca.mtimes(torque_arms, forces)
        thrust = ca.sum1(forces)
        R = quat_rotation(q)
        p_dot = ca.mtimes(R, v)
        q_dot = quat_rate(q, w)
        gravity_body = ca.mtimes(R.T, ca.DM([0.0, 0.0, -prm.gravity]))
        v_dot = -ca.cross(w, v) + gravity_body + ca.vertcat(0, 0, thrust / prm.mass)
        w_dot = ca.mtimes(np.linalg.inv(J), tau - ca.cross(w, ca.mtimes(J, w)))
        return ca.vertcat(p_dot, q_dot, v_dot, w_dot)

    @property
    def motor_slice(self) -> slice:
        """Where the motor states are (empty without ``motor_tau``)."""
        return slice(STATE.size, STATE.size + (4 if self.motor_tau else 0))

    @property
    def disturbance_slice(self) -> slice:
        """Where the disturbance acceleration is (empty without ``disturbance``)."""
        start = self.motor_slice.stop
        return slice(start, start + (3 if self.disturbance else 0))

    @property
    def augmented(self) -> bool:
        return self.nx != STATE.size

    @property
    def state_names(self) -> tuple[str, ...]:
        names = STATE.names
        if self.motor_tau:
            names += ("m1", "m2", "m3", "m4")
        if self.disturbance:
            names += ("dx", "dy", "dz")
        return names

    def augment(self, x: np.ndarray, motors: np.ndarray | None = None, d: np.ndarray | None = None) -> np.ndarray:
        """The model state (nx,) of a 13-state ``x``: motor states (default: the hover input) and
        disturbance (default: zero) appended as this model carries them."""
        parts = [np.asarray(x, dtype=float)[: STATE.size]]
        if self.motor_tau:
            parts.append(self.hover_input() if motors is None else np.asarray(motors, dtype=float))
        if self.disturbance:
            parts.append(np.zeros(3) if d is None else np.asarray(d, dtype=float))
        return np.concatenate(parts)

    def rigid(self) -> Dynamics:
        """The same vehicle without augmentations (13 states)."""
        return self if not self.augmented else Dynamics(self.params, self.input_model)

    def hover_input(self) -> np.ndarray:
        """The input (4,) that holds the vehicle at rest, level, in the input model's unit."""
        if self.input_model is InputModel.MOTOR_SPEED_KRPM:
            return np.full(4, self.params.hover_motor_speed)
        return np.full(4, self.params.hover_thrust_per_motor)

    def rotor_forces_of(self, u: np.ndarray) -> np.ndarray:
        """Rotor forces (4,) in N for a numeric input."""
        return np.asarray(self.rotor_forces(u)).ravel()

    def xdot(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Numeric evaluation of f(x, u), shape (nx,)."""
        return np.asarray(self.f(x, u)).ravel()


def hover_state(position: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0)) -> np.ndarray:
    """The state (13,) of a vehicle at rest, level, facing +x, at ``position`` (m)."""
    x = np.zeros(STATE.size)
    x[STATE.p] = position
    x[STATE.q] = (1.0, 0.0, 0.0, 0.0)
    return x


# ---- quaternion <-> Euler helpers (numpy; ZYX convention, radians) -------------------------------


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Scalar-first unit quaternion of ZYX Euler angles (rad): R = Rz(yaw) Ry(pitch) Rx(roll).

    Positive roll drops the right side (rotation about body +x, y left), positive pitch lowers the
    nose (about +y), positive yaw turns the nose left (about +z).
    """
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in rad of a scalar-first quaternion (any norm > 0).

    Pitch is in [-pi/2, pi/2]; roll and yaw in (-pi, pi].
    """
    qw, qx, qy, qz = np.asarray(q, dtype=float) / np.linalg.norm(q)
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """Numeric R(q) (3, 3), body -> world."""
    # The formula of quat_rotation in numpy: this runs in per-step loops (estimator, PID baseline),
    # where building a CasADi expression for each call cost ~0.27 ms.
    qw, qx, qy, qz = np.asarray(q, dtype=float)
    return np.array(
        [
            [1 - 2 * (qy**2 + qz**2), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx**2 + qz**2), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx**2 + qy**2)],
        ]
    )
