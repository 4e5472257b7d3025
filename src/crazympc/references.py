"""Time-varying references: what the closed loop tracks, as a state at any time and over a horizon.

A :class:`Reference` gives the reference state at time t (``at``) and at the nodes of a horizon
(``horizon``: the states at t0, t0 + h, ..., t0 + N h, the ``(N+1, 13)`` node-by-node reference the
NLP takes as parameters, see :meth:`crazympc.transcription.base.Nlp.parameters`). The state follows
the layout of :mod:`crazympc.dynamics`:

* position: the path's, world frame, m;
* attitude: level, at a fixed yaw (rad, about world z; 0 faces +x). A level reference does not ask
  for the tilt the path's acceleration needs; the controller tilts as the dynamics require;
* velocity: the path's derivative expressed in the BODY frame of the reference attitude,
  ``v_body = R(q_ref)^T dp/dt`` (the state's velocity is body-frame, ``p_dot = R(q) v``);
* body rates: zero (level at a fixed yaw).

Paths (t in s, omega = 2 pi / period, c the centre):

=============  ===================================================================================
``SetPoint``   constant: at rest, level, at ``position`` (the set-point tasks' reference)
``Circle``     ``c + r (cos wt, sin wt, 0)``: counter-clockwise seen from above, starts at ``c + (r, 0, 0)``
``Figure8``    ``c + (a_x sin wt, a_y sin 2wt, 0)``: a 1:2 Lissajous figure through c at t = 0 and T/2
``Helix``      the circle with ``z = c_z + climb t / T``: ``climb`` m gained per turn (negative: down)
=============  ===================================================================================

:func:`feasibility` samples a path and checks it against an OCP's bounds before a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np

from crazympc.dynamics import STATE, euler_to_quat, hover_state, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.ocp import Ocp


class PathKind(StrEnum):
    """The reference of a task, by name."""

    SETPOINT = "setpoint"
    CIRCLE = "circle"
    FIGURE8 = "figure8"
    HELIX = "helix"


@runtime_checkable
class Reference(Protocol):
    """A reference state trajectory (13 states, SI units, the layout of :mod:`crazympc.dynamics`)."""

    def at(self, t: float) -> np.ndarray:
        """The reference state (13,) at time ``t`` s."""
        ...

    def horizon(self, t0: float, N: int, h: float) -> np.ndarray:
        """The reference states (N+1, 13) at ``t0 + k h``, k = 0..N."""
        ...


class _LevelPath:
    """Shared part of the paths: a world-frame position and its derivatives, level at a fixed yaw.

    Subclasses define ``derivative(t, order)`` (the ``order``-th time derivative of the position,
    world frame, m/s^order; ``t`` a float or an array, result ``(..., 3)``), ``period`` (s) and ``yaw``
    (rad).
    """

    period: float
    yaw: float

    def derivative(self, t: float | np.ndarray, order: int) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def attitude(self) -> np.ndarray:
        """The reference quaternion (4,): level at ``yaw``."""
        return euler_to_quat(0.0, 0.0, self.yaw)

    @cached_property
    def _rotation(self) -> np.ndarray:
        """R(q_ref) (3, 3), body -> world, of the constant reference attitude."""
        return rotation_matrix(self.attitude())

    def at(self, t: float) -> np.ndarray:
        """The reference state (13,) at ``t`` s: position, level attitude, body velocity, zero rates."""
        x = hover_state(self.derivative(float(t), 0))
        x[STATE.q] = self.attitude()
        x[STATE.v] = self._rotation.T @ self.derivative(float(t), 1)
        return x

    def horizon(self, t0: float, N: int, h: float) -> np.ndarray:
        """The reference states (N+1, 13) at ``t0 + k h``, k = 0..N."""
        t = float(t0) + float(h) * np.arange(int(N) + 1)
        xs = np.zeros((len(t), STATE.size))
        xs[:, STATE.p] = self.derivative(t, 0)
        xs[:, STATE.q] = self.attitude()
        xs[:, STATE.v] = self.derivative(t, 1) @ self._rotation  # rows: R^T v
        return xs

    def start_state(self) -> np.ndarray:
        """At rest, level at the reference yaw, at the path's start point ``at(0)`` (13,)."""
        x = hover_state(self.derivative(0.0, 0))
        x[STATE.q] = self.attitude()
        return x


def _harmonic(amplitude: float, omega: float, phase: float, t: float | np.ndarray, order: int) -> np.ndarray:
    """The ``order``-th derivative of ``amplitude sin(omega t + phase)``."""
    return amplitude * omega**order * np.sin(omega * np.asarray(t, dtype=float) + phase + order * math.pi / 2)


def _vector(values: tuple[float, ...] | np.ndarray, n: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise ConfigError(f"{name} must be {n} finite numbers, got {np.asarray(values).ravel().tolist()}")
    return arr


def _positive(value: float, name: str, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} must be a positive number of {unit}, got {value!r}")
    return float(value)


def _finite(value: float, name: str, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number of {unit}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class SetPoint(_LevelPath):
    """A constant reference: at rest, level at ``yaw`` rad, at ``position`` (3,) m.

    ``at(t)`` is the set-point tasks' reference state exactly (``hover_state(position)`` for yaw 0).
    """

    position: tuple[float, ...] = (0.0, 0.0, 0.5)
    yaw: float = 0.0

    period = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", tuple(float(v) for v in _vector(self.position, 3, "SetPoint.position")))
        _finite(self.yaw, "SetPoint.yaw", "rad")

    def derivative(self, t: float | np.ndarray, order: int) -> np.ndarray:
        shape = (*np.shape(t), 3)
        if order == 0:
            return np.broadcast_to(np.asarray(self.position), shape).copy()
        return np.zeros(shape)


@dataclass(frozen=True)
class Circle(_LevelPath):
    """``c + r (cos wt, sin wt, 0)``, w = 2 pi / period: counter-clockwise from ``c + (r, 0, 0)``.

    Attributes:
        center: c (3,), m.
        radius: r, m.
        period: One turn, s.
        yaw: Reference heading, rad.
    """

    center: tuple[float, ...] = (0.0, 0.0, 0.5)
    radius: float = 0.5
    period: float = 8.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        object.__setattr__(self, "center", tuple(float(v) for v in _vector(self.center, 3, f"{name}.center")))
        _positive(self.radius, f"{name}.radius", "m")
        _positive(self.period, f"{name}.period", "s")
        _finite(self.yaw, f"{name}.yaw", "rad")

    @property
    def omega(self) -> float:
        """Angular frequency, rad/s."""
        return 2 * math.pi / self.period

    def derivative(self, t: float | np.ndarray, order: int) -> np.ndarray:
        w, r = self.omega, self.radius
        x = _harmonic(r, w, math.pi / 2, t, order) + (self.center[0] if order == 0 else 0.0)
        y = _harmonic(r, w, 0.0, t, order) + (self.center[1] if order == 0 else 0.0)
        z = np.full(np.shape(t), self.center[2] if order == 0 else 0.0)
        return np.stack([x, y, z], axis=-1)


@dataclass(frozen=True)
class Helix(Circle):
    """The :class:`Circle` climbing ``climb`` m per turn: ``z = c_z + climb t / period``.

    Attributes:
        center: c (3,), m: the centre of the first turn's circle at t = 0 (the start is ``c + (r, 0, 0)``).
        radius: r, m.
        period: One turn, s.
        climb: Height gained per turn, m (negative: descending).
        yaw: Reference heading, rad.
    """

    center: tuple[float, ...] = (0.0, 0.0, 0.3)
    climb: float = 0.2

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self.climb, "Helix.climb", "m")

    def derivative(self, t: float | np.ndarray, order: int) -> np.ndarray:
        out = super().derivative(t, order)
        if order == 0:
            out[..., 2] += self.climb * np.asarray(t, dtype=float) / self.period
        elif order == 1:
            out[..., 2] += self.climb / self.period
        return out


@dataclass(frozen=True)
class Figure8(_LevelPath):
    """``c + (a_x sin wt, a_y sin 2wt, 0)``, w = 2 pi / period: a 1:2 Lissajous figure-8.

    It starts at c heading into the +x, +y quadrant, reaches ``c + (a_x, 0, 0)`` at T/4, c again at
    T/2 and ``c - (a_x, 0, 0)`` at 3T/4; the lobes reach ``y = c_y +- a_y`` at T/8 and 3T/8.

    Attributes:
        center: c (3,), m.
        amplitudes: (a_x, a_y), m: the half-width along x and the lobes' half-height along y.
        period: One figure-8, s.
        yaw: Reference heading, rad.
    """

    center: tuple[float, ...] = (0.0, 0.0, 0.5)
    amplitudes: tuple[float, ...] = (0.6, 0.3)
    period: float = 8.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", tuple(float(v) for v in _vector(self.center, 3, "Figure8.center")))
        amps = _vector(self.amplitudes, 2, "Figure8.amplitudes")
        for i, a in enumerate(amps):
            _positive(float(a), f"Figure8.amplitudes[{i}]", "m")
        object.__setattr__(self, "amplitudes", tuple(float(a) for a in amps))
        _positive(self.period, "Figure8.period", "s")
        _finite(self.yaw, "Figure8.yaw", "rad")

    @property
    def omega(self) -> float:
        """Angular frequency of the x motion, rad/s (y moves at twice it)."""
        return 2 * math.pi / self.period

    def derivative(self, t: float | np.ndarray, order: int) -> np.ndarray:
        w, (ax, ay) = self.omega, self.amplitudes
        x = _harmonic(ax, w, 0.0, t, order) + (self.center[0] if order == 0 else 0.0)
        y = _harmonic(ay, 2 * w, 0.0, t, order) + (self.center[1] if order == 0 else 0.0)
        z = np.full(np.shape(t), self.center[2] if order == 0 else 0.0)
        return np.stack([x, y, z], axis=-1)


# ---- feasibility -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PathDemand:
    """What a sampled path asks of the vehicle (the largest values over the samples).

    Attributes:
        duration: Sampled time span, s.
        position_min, position_max: Extent of the path (3,), m.
        velocity: Largest |body velocity| per axis (3,), m/s.
        tilt: Largest tilt of the thrust axis that the path's acceleration needs, rad.
        rate: Largest |body rate| per axis (3,) that turning the thrust axis needs, rad/s.
        thrust: Largest total thrust the path needs, N.
    """

    duration: float
    position_min: np.ndarray
    position_max: np.ndarray
    velocity: np.ndarray
    tilt: float
    rate: np.ndarray
    thrust: float


def path_demand(reference: _LevelPath, mass: float, gravity: float, duration: float, dt: float = 0.005) -> PathDemand:
    """Sample ``reference`` on [0, duration] every ``dt`` s (and at the end) and measure its demands.

    The thrust must point along ``a + g e_z`` (a: the path's acceleration, world frame), so the tilt
    is the angle of ``n = (a + g e_z) / |a + g e_z|`` from vertical, and the axis turns at
    ``n x n_dot`` with ``n_dot = (j - (j . n) n) / |a + g e_z|`` (j: the jerk). For small tilts
    this is the level-flight estimate tilt ~ |a_horizontal| / g, tilt rate ~ |j_horizontal| / g. The
    body rates are that angular velocity in the reference's yaw frame (exact for the roll/pitch
    axes at zero tilt, an estimate otherwise).

    Args:
        reference: A path with ``derivative(t, order)`` (the classes of this module).
        mass: Vehicle mass, kg.
        gravity: Gravitational acceleration, m/s^2.
        duration: Time span to sample, s.
        dt: Sampling step, s.
    """
    _positive(duration, "duration", "s")
    _positive(dt, "dt", "s")
    t = np.append(np.arange(0.0, duration, dt), duration)
    p, v, a, j = (reference.derivative(t, k) for k in range(4))
    R = reference._rotation
    v_body = v @ R
    thrust_dir = a + np.array([0.0, 0.0, gravity])
    norm = np.linalg.norm(thrust_dir, axis=-1, keepdims=True)
    n = thrust_dir / norm
    n_dot = (j - np.sum(j * n, axis=-1, keepdims=True) * n) / norm
    omega_body = np.cross(n, n_dot) @ R
    tilt = np.arccos(np.clip(n[:, 2], -1.0, 1.0))
    return PathDemand(
        duration=float(duration),
        position_min=p.min(axis=0),
        position_max=p.max(axis=0),
        velocity=np.abs(v_body).max(axis=0),
        tilt=float(tilt.max()),
        rate=np.abs(omega_body).max(axis=0),
        thrust=float(mass * norm.max()),
    )


def feasibility(reference: Reference, ocp: Ocp, duration: float | None = None, dt: float = 0.005) -> PathDemand:
    """Check that a reference stays within an OCP's box, velocity and rate bounds and input range.

    Samples the reference over [0, duration] (default one period; a constant reference: its point)
    and checks: the position box; the body-velocity bound per axis; the body rates needed to turn
    the thrust axis as the path's jerk requires (see :func:`path_demand`) against the rate bound
    per axis; and the largest thrust against the rotors' maximum at ``ocp.u_max``. Give the run's
    length plus the horizon (``max_time + N h``) as ``duration``: the controller looks ahead.

    Args:
        reference: One of this module's references.
        ocp: The OCP whose bounds apply (its dynamics give mass, gravity and rotor forces).
        duration: Time span to check, s.
        dt: Sampling step, s.

    Returns:
        The path's demands.

    Raises:
        ConfigError: a bound is violated (the message names the bound, the needed value, when,
            and the limit), or the reference is not one of this module's.
    """
    if not isinstance(reference, _LevelPath):
        kind = type(reference).__name__
        raise ConfigError(f"feasibility: cannot sample a {kind}; use SetPoint, Circle, Figure8 or Helix")
    params = ocp.dynamics.params
    if duration is None:
        duration = reference.period if math.isfinite(reference.period) else dt
    demand = path_demand(reference, params.mass, params.gravity, duration, dt)
    name = type(reference).__name__
    span = f"over the first {demand.duration:g} s"
    lo, hi = ocp.x_min, ocp.x_max
    for i, axis in enumerate("xyz"):
        k = STATE.p.start + i
        if demand.position_min[i] < lo[k] or demand.position_max[i] > hi[k]:
            raise ConfigError(
                f"{name} reference leaves the position box {span}: {axis} spans "
                f"[{demand.position_min[i]:.3g}, {demand.position_max[i]:.3g}] m, the bound "
                f"(ocp.position_min/max) is [{lo[k]:g}, {hi[k]:g}] m; move or shrink the path"
            )
    for i, axis in enumerate("xyz"):
        k = STATE.v.start + i
        limit = min(-lo[k], hi[k])
        if demand.velocity[i] > limit:
            raise ConfigError(
                f"{name} reference needs a body velocity |v{axis}| of {demand.velocity[i]:.3g} m/s {span}, "
                f"above the velocity bound ocp.velocity_max = {limit:g} m/s; lengthen the period or shrink the path"
            )
    for i, axis in enumerate("xyz"):
        k = STATE.w.start + i
        limit = min(-lo[k], hi[k])
        if demand.rate[i] > limit:
            raise ConfigError(
                f"{name} reference needs a body rate |w{axis}| of about {demand.rate[i]:.3g} rad/s {span} "
                f"(tilting the thrust axis as the path's jerk requires; largest tilt "
                f"{math.degrees(demand.tilt):.3g} deg), above the rate bound ocp.rate_max = {limit:g} rad/s; "
                f"lengthen the period or shrink the path"
            )
    thrust_max = float(np.sum(ocp.dynamics.rotor_forces_of(ocp.u_max)))
    if demand.thrust > thrust_max:
        raise ConfigError(
            f"{name} reference needs a total thrust of {demand.thrust:.3g} N {span}, above the "
            f"{thrust_max:.3g} N of four rotors at ocp.u_max; lengthen the period or shrink the path"
        )
    return demand
