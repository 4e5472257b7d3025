"""The setpoint of a period for the input source the supervisor chose: the plan (fresh or previous),
the hover controller (fallback or safe landing), a blind descent, or motors off."""

from __future__ import annotations

from typing import Any

import numpy as np

from crazympc.crazyflie.flight.course import Course
from crazympc.crazyflie.flight.prediction import Plan, flown_input
from crazympc.crazyflie.hover import HoverController
from crazympc.crazyflie.link import Clock
from crazympc.crazyflie.supervisor import InputMode
from crazympc.dynamics import STATE, Dynamics
from crazympc.flight_options import FlightOptions
from crazympc.setpoint import RpytSetpoint, ThrustMap, attitude_setpoint, inputs_for_thrust, plan_to_setpoint

#: (setpoint sent, the model's input it stands for, planned total force N, extra log fields)
Command = tuple[RpytSetpoint, np.ndarray, float, dict[str, Any]]


class SetpointSource:
    """Turns an input mode into the setpoint to send.

    Args:
        dynamics: The controller's model; ``thrust_map``: force -> command.
        options: The flight's options (setpoint options, hover gains, landing speed, blind descent).
        course: The flight's references (the landing's start).
        clock: The loop's clock (plans are sampled at its current time).
    """

    def __init__(self, dynamics: Dynamics, thrust_map: ThrustMap, options: FlightOptions, course: Course, clock: Clock):
        self.dynamics, self.thrust_map, self.options = dynamics, thrust_map, options
        self.course, self.clock = course, clock
        self.mass, self.gravity = dynamics.params.mass, dynamics.params.gravity
        self.hover = HoverController(self.mass, self.gravity, options.hover_gains)
        self.hover_point: np.ndarray | None = None
        self._last_hover_t: float | None = None

    def note_mode(self, mode: InputMode, x: np.ndarray | None) -> None:
        """The hover fallback holds the position where it began (``x``: the valid measured state)."""
        if mode is InputMode.HOVER and self.hover_point is None and x is not None:
            self.hover_point = x[STATE.p].copy()
        elif mode is not InputMode.HOVER:
            self.hover_point = None

    def command(self, mode: InputMode, t: float, x: np.ndarray | None, plan: Plan | None, correction: float) -> Command:
        """The setpoint for ``mode`` at ``t`` with the online thrust ``correction`` applied."""
        sopts = self.options.setpoint
        if mode in (InputMode.SOLUTION, InputMode.PREVIOUS_PLAN) and plan is not None:
            tau = max(self.clock.now() - plan.t0, 0.0)
            ps = plan_to_setpoint(
                plan.x, plan.u, plan.h, self.dynamics, self.thrust_map, sopts, t=tau, thrust_scale=correction
            )
            return ps.setpoint, flown_input(plan, tau, self.dynamics, sopts), ps.total_force, {"plan_tau": tau}
        if mode in (InputMode.HOVER, InputMode.SAFE_LAND) and x is not None:
            return self._hover(mode, t, x, correction)
        if mode is InputMode.MOTORS_OFF:
            return RpytSetpoint.zero(), np.zeros(4), 0.0, {}
        # blind: level, thrust ramped from 95 % to 85 % of the model's weight over the blind descent
        land_start = self.course.land_start
        t_land = land_start[0] if land_start is not None else t
        frac = min(max((t - t_land) / self.options.supervisor.blind_land_time, 0.0), 1.0)
        force = self.mass * self.gravity * (0.95 - 0.10 * frac)
        sp = attitude_setpoint(0.0, 0.0, 0.0, correction * force, self.thrust_map, sopts)
        return sp, inputs_for_thrust(force, self.dynamics), force, {}

    def _hover(self, mode: InputMode, t: float, x: np.ndarray, correction: float) -> Command:
        """The hover controller holding the fallback point, or descending in place (safe landing)."""
        dt = 0.0 if self._last_hover_t is None else min(t - self._last_hover_t, 0.1)
        self._last_hover_t = t
        if mode is InputMode.HOVER:
            p_ref = self.hover_point if self.hover_point is not None else x[STATE.p]
            cmd = self.hover.update(x, p_ref, dt)
        else:
            land_speed = self.options.land_speed
            t_land, p = self.course.land_start if self.course.land_start is not None else (t, x[STATE.p])
            z_ref = p[2] - land_speed * (t - t_land)
            v_ref = np.array([0.0, 0.0, -land_speed if z_ref > 0 else 0.0])
            cmd = self.hover.update(x, np.array([p[0], p[1], max(z_ref, -0.2)]), dt, v_ref=v_ref)
        sp = attitude_setpoint(
            cmd.roll, cmd.pitch, cmd.psi_dot, correction * cmd.total_force, self.thrust_map, self.options.setpoint
        )
        return sp, inputs_for_thrust(cmd.total_force, self.dynamics), cmd.total_force, {}
