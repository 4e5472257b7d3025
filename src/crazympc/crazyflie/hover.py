"""A simple position controller for what the NMPC does not do: calibration, hover fallback, safe landing.

Cascaded PD (+ integral on the height) on the measured state, producing the same attitude setpoint the
NMPC path produces: world-frame desired acceleration
``a = kp (p_ref - p) + kd (v_ref - v) (+ ki * integral of the height error)``, tilt from the
horizontal part (small angles, rotated by the heading: pitch = a_x_body / g, roll = -a_y_body / g, in
the ``send_setpoint`` signs), and total force ``m (g + a_z) / cos(tilt)``. Pure: the integral is the
only state, advanced by :meth:`HoverController.update`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crazympc.crazyflie.link import rotation
from crazympc.dynamics import STATE, quat_to_euler
from crazympc.errors import ConfigError
from crazympc.flight_options import HoverGains

__all__ = ["HoverCommand", "HoverController", "HoverGains"]


@dataclass(frozen=True)
class HoverCommand:
    """Right-handed roll and pitch (rad), CCW yaw rate (rad/s) and total force (N, model units)."""

    roll: float
    pitch: float
    psi_dot: float
    total_force: float


class HoverController:
    """Holds (or moves slowly to) a position with level-ish flight.

    Args:
        mass: The model's mass, kg (the force is in the model's newtons, corrected downstream).
        gravity: m/s^2.
        gains: :class:`HoverGains`.
    """

    def __init__(self, mass: float, gravity: float = 9.81, gains: HoverGains | None = None):
        if not (isinstance(mass, (int, float)) and math.isfinite(mass) and mass > 0):
            raise ConfigError(f"hover controller mass = {mass!r} kg must be positive")
        self.mass = float(mass)
        self.gravity = float(gravity)
        self.gains = gains or HoverGains()
        self.integral = 0.0

    def reset(self, integral: float = 0.0) -> None:
        """Forget the height integral (or set it, in m s)."""
        self.integral = float(integral)

    def update(
        self,
        x: np.ndarray,
        p_ref: np.ndarray,
        dt: float,
        v_ref: np.ndarray | None = None,
        integrate: bool = True,
        hold_xy: bool = True,
    ) -> HoverCommand:
        """One step for the measured state ``x`` (13, body velocity) toward ``p_ref`` (3,) m.

        Args:
            x: Measured state.
            p_ref: Reference position, m.
            dt: Time since the last update, s (for the integral).
            v_ref: Reference world velocity (3,), m/s (default 0).
            integrate: Advance the height integral (freeze it on the ground).
            hold_xy: Control the horizontal position; otherwise level attitude.
        """
        g = self.gains
        x = np.asarray(x, dtype=float)
        p = x[STATE.p]
        R = rotation(x[STATE.q])
        v = R @ x[STATE.v]
        vr = np.zeros(3) if v_ref is None else np.asarray(v_ref, dtype=float)
        e = np.asarray(p_ref, dtype=float) - p
        if integrate and dt > 0:
            limit = g.integral_limit * self.gravity / g.ki_z if g.ki_z > 0 else 0.0
            self.integral = float(np.clip(self.integral + e[2] * dt, -limit, limit))
        # the PD part is bounded; the integral (bounded by integral_limit) comes on top: it is the
        # thrust-map or mass error it absorbs, which may exceed max_accel_z (a vehicle 47 % stronger
        # than the guess hovers at -3.1 m/s^2 of the guess's acceleration)
        a_pd = g.kp_z * e[2] + g.kd_z * (vr[2] - v[2])
        a_z = float(np.clip(a_pd, -g.max_accel_z, g.max_accel_z)) + g.ki_z * self.integral
        _, _, yaw = quat_to_euler(x[STATE.q])
        if hold_xy:
            a_w = g.kp_xy * e[:2] + g.kd_xy * (vr[:2] - v[:2])
            c, s = math.cos(yaw), math.sin(yaw)
            a_bx = c * a_w[0] + s * a_w[1]
            a_by = -s * a_w[0] + c * a_w[1]
            lim = math.radians(g.max_tilt_deg)
            pitch = float(np.clip(a_bx / self.gravity, -lim, lim))
            roll = float(np.clip(-a_by / self.gravity, -lim, lim))
        else:
            roll = pitch = 0.0
        tilt_cos = max(math.cos(roll) * math.cos(pitch), 0.5)
        force = self.mass * (self.gravity + a_z) / tilt_cos
        return HoverCommand(roll, pitch, 0.0, max(force, 0.0))
