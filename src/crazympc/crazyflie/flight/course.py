"""Where the vehicle should be in each phase: the take-off point, the ramp to the task target, the
target, a path task's reference while it is tracked, and the descending landing ramp, as the NMPC's
reference."""

from __future__ import annotations

import numpy as np

from crazympc.crazyflie.supervisor import LandMode, Phase, Transition
from crazympc.dynamics import STATE, hover_state
from crazympc.errors import ConfigError
from crazympc.references import Reference


class Course:
    """The references of one flight.

    A set-point task flies to ``target``. A path task (``path`` given) first flies to the path's start
    point ``path.at(0)`` (the target until the path has been tracked), then, in the PATH phase, hands
    the NMPC the path node by node over its horizon, ``path.horizon(t0 - t_path, N, h)`` with the time
    counted from the start of the PATH phase, and afterwards flies to and holds the path's end point
    ``path.at(path_time)``.

    Args:
        target: The task's target position (3,), m (a path task: ignored, the path's start is used).
        h: The controller's interval length, s; ``N``: its number of intervals.
        land_speed: Descent speed of the landing reference, m/s.
        reference_speed: Speed of the straight-line ramp from the take-off point to the target, m/s
            (``None``: a step).
        path: A path task's reference (``None``: a set-point task).
        path_time: How long the path is tracked, s (a path task only).

    Attributes:
        takeoff_point: Set before the take-off, m.
        land_start: (time, position) the current landing descends from.
        track_ramp: (start time, end time, start point) of the ramp to the target.
        path_start: When the PATH phase began, s on the loop's clock (``None`` before).
        start_point, end_point: A path's start and end positions (3,), m (``None``: a set-point task).
    """

    def __init__(
        self,
        target: np.ndarray,
        h: float,
        N: int,
        land_speed: float,
        reference_speed: float | None,
        path: Reference | None = None,
        path_time: float | None = None,
    ):
        self.h, self.N = h, N
        self.land_speed, self.reference_speed = land_speed, reference_speed
        self.path, self.path_time = path, path_time
        self.start_point: np.ndarray | None = None
        self.end_point: np.ndarray | None = None
        self.attitude = hover_state(np.zeros(3))[STATE.q]
        if path is not None:
            if path_time is None:
                raise ConfigError("a path task needs its path_time")
            self.start_point = path.at(0.0)[STATE.p].copy()
            self.end_point = path.at(path_time)[STATE.p].copy()
            self.attitude = path.at(0.0)[STATE.q].copy()
            target = self.start_point
        self.target = np.asarray(target, dtype=float)
        self.takeoff_point = np.zeros(3)
        self.land_start: tuple[float, np.ndarray] | None = None
        self.track_ramp: tuple[float, float, np.ndarray] | None = None
        self.path_start: float | None = None

    def _rest(self, p: np.ndarray) -> np.ndarray:
        """At rest at ``p`` (3,) m, level at the task's heading (13,)."""
        x = hover_state(p)
        x[STATE.q] = self.attitude
        return x

    def path_reference(self, t: float) -> np.ndarray | None:
        """The path's reference position (3,) m at loop time ``t`` s (``None`` outside the PATH phase)."""
        if self.path is None or self.path_start is None:
            return None
        return self.path.at(t - self.path_start)[STATE.p]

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
        if phase is Phase.PATH and self.path is not None and self.path_start is not None:
            return self.path.horizon(t0 - self.path_start, self.N, self.h)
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
            ref = np.tile(self._rest(self.target), (self.N + 1, 1))
            ref[:, STATE.p] = p_a + frac[:, None] * (self.target - p_a)
            moving = (times < t_b)[:, None]
            ref[:, STATE.v] = np.where(moving, (self.target - p_a) / (t_b - t_a), 0.0)
            return ref
        return self._rest(self.target)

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
        if tr.target is Phase.PATH:
            self.path_start = t
        if tr.source is Phase.PATH and self.end_point is not None:
            self.target = self.end_point.copy()  # then hold the path's end point
        if tr.target is not Phase.LAND:
            return False
        if tr.source is not Phase.LAND or tr.land_mode is not LandMode.NMPC:
            # a landing (or its escalation) descends from where the vehicle is now
            self.land_start = (t, position.copy())
            return True
        return False
