"""Where the vehicle should be in each phase: the take-off point, the ramp to the task target, the
target, and the descending landing ramp, as the NMPC's reference."""

from __future__ import annotations

import numpy as np

from crazympc.crazyflie.supervisor import LandMode, Phase, Transition
from crazympc.dynamics import STATE, hover_state


class Course:
    """The references of one flight.

    Args:
        target: The task's target position (3,), m.
        h: The controller's interval length, s; ``N``: its number of intervals.
        land_speed: Descent speed of the landing reference, m/s.
        reference_speed: Speed of the straight-line ramp from the take-off point to the target, m/s
            (``None``: a step).

    Attributes:
        takeoff_point: Set before the take-off, m.
        land_start: (time, position) the current landing descends from.
        track_ramp: (start time, end time, start point) of the ramp to the target.
    """

    def __init__(self, target: np.ndarray, h: float, N: int, land_speed: float, reference_speed: float | None):
        self.target = np.asarray(target, dtype=float)
        self.h, self.N = h, N
        self.land_speed, self.reference_speed = land_speed, reference_speed
        self.takeoff_point = np.zeros(3)
        self.land_start: tuple[float, np.ndarray] | None = None
        self.track_ramp: tuple[float, float, np.ndarray] | None = None

    def phase_target(self, phase: Phase) -> np.ndarray:
        """The point the deviation is measured from: take-off point, landing point or task target, m."""
        if phase is Phase.TAKEOFF:
            return self.takeoff_point
        if phase is Phase.LAND and self.land_start is not None:
            p = self.land_start[1]
            return np.array([p[0], p[1], 0.0])
        return self.target

    def reference(self, phase: Phase, t0: float) -> np.ndarray:
        """The NMPC reference for the plan starting at ``t0``: a state (13,), or one per node (N+1, 13)."""
        times = t0 + self.h * np.arange(self.N + 1)
        if phase is Phase.TAKEOFF:
            return hover_state(self.takeoff_point)
        if phase is Phase.LAND and self.land_start is not None:
            t_land, p = self.land_start
            ref = np.tile(hover_state(p), (self.N + 1, 1))
            z = np.maximum(p[2] - self.land_speed * (times - t_land), 0.0)
            ref[:, 2] = z
            ref[:, 9] = np.where(z > 0.0, -self.land_speed, 0.0)
            return ref
        if self.track_ramp is not None and times[0] < self.track_ramp[1]:
            # on the way from the take-off point to the target at reference_speed (level: body = world)
            t_a, t_b, p_a = self.track_ramp
            frac = np.clip((times - t_a) / (t_b - t_a), 0.0, 1.0)
            ref = np.tile(hover_state(self.target), (self.N + 1, 1))
            ref[:, STATE.p] = p_a + frac[:, None] * (self.target - p_a)
            moving = (times < t_b)[:, None]
            ref[:, STATE.v] = np.where(moving, (self.target - p_a) / (t_b - t_a), 0.0)
            return ref
        return hover_state(self.target)

    def on_transition(self, tr: Transition, t: float, position: np.ndarray) -> bool:
        """Follow a phase change at ``t``; ``position`` (m) is where the vehicle is (or was last seen).

        Returns:
            A landing starts from ``position`` now (a new landing, or an escalation to a mode the
            NMPC does not fly).
        """
        if tr.source is Phase.TAKEOFF and tr.target is Phase.TRACK and self.reference_speed is not None:
            distance = float(np.linalg.norm(self.target - self.takeoff_point))
            if distance > 1e-6:
                self.track_ramp = (t, t + distance / self.reference_speed, self.takeoff_point.copy())
        if tr.target is not Phase.LAND:
            return False
        if tr.source is not Phase.LAND or tr.land_mode is not LandMode.NMPC:
            # a landing (or its escalation) descends from where the vehicle is now
            self.land_start = (t, position.copy())
            return True
        return False
