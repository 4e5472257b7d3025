"""Identify the vehicle's thrust scale, motor time constant, drag, latency and inertia scale from logs.

**The translational model** is the translational part of the project's rigid body
(:mod:`crazympc.dynamics`) driven by the thrust the firmware makes of each setpoint sent:

* the setpoint's base thrust command becomes the nominal total force ``F_nom`` of the flight's own
  thrust map (:class:`crazympc.setpoint.ThrustMap`, the one in the log's header; the legacy mixer's
  roll, pitch and yaw terms cancel in the sum of the four motors), held from the time the setpoint
  takes effect, ``latency`` after it was sent, until the next one does;
* the rotors follow with a first-order lag ``tau`` (exact zero-order-hold discretisation of each 1 ms
  grid step's mean command);
* the world acceleration is ``a = k F_lag b3 / m - g e_z - D v / m``, with ``b3`` the measured thrust
  axis (third column of R(q)), ``m`` the mass of the flight's model, ``v`` the measured world velocity
  and ``D = diag(d_xy, d_xy, d_z)`` a linear drag (N/(m/s), the unit of ``plant.drag``);
* each state sample was measured ``latency`` before it reached the flight loop.

``k`` is the thrust scale: the vehicle's force per command over its mass, relative to the map's over
the model's mass (a vehicle 15 % heavier than the model on the model's map has ``k = 1/1.15``).
``latency`` is the one-way delay (setpoints and samples alike; only their sum, the round trip, is
seen, and it is split in half): from the setpoint sent to its effect on the commanded thrust, and
from the measurement to its arrival.

The residual is, per pair of consecutive airborne state samples, the measured change of world velocity
minus the model's integral of ``a`` between them (three per pair). ``scipy.optimize.least_squares``
fits ``theta = (k, tau, d_xy, d_z, latency)`` (the latency only when it is not given); the covariance
is ``s^2 (J^T J)^-1`` with the residual variance ``s^2 = |r|^2 / (n - p)``. A parameter whose
standard deviation exceeds its resolution (:data:`RESOLUTION`) is not excited by the logs: it is
reported as such, fixed at its prior value and the others are fitted again.

**The inertia scale** is then fitted to the attitude response with ``k``, ``tau`` and the latency
held at their estimates (:mod:`crazympc.crazyflie.identify_attitude`: the emulated firmware's PID
cascade driving the rigid body's rotation); it is excited by attitude steps
(``calibrate --attitude-steps``) and not by a log without them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from crazympc.crazyflie.flightlog import FlightLog, read_flight_log
from crazympc.crazyflie.identify_attitude import STEP_RATE, AttitudeFit, fit_inertia
from crazympc.crazyflie.identify_log import IdentificationError, LogData, log_data
from crazympc.crazyflie.profile import VehicleProfile, profile_name
from crazympc.dynamics import STATE, rotation_matrix
from crazympc.errors import ConfigError

__all__ = [
    "NAMES",
    "PRIOR",
    "RESOLUTION",
    "Estimate",
    "IdentificationError",
    "IdentificationResult",
    "identified_profile",
    "identify",
]

#: The translational parameters, in the order of ``theta``.
NAMES = ("thrust_scale", "motor_time_constant", "drag_xy", "drag_z", "latency")
UNITS = {
    "thrust_scale": "",
    "motor_time_constant": "s",
    "drag_xy": "N/(m/s)",
    "drag_z": "N/(m/s)",
    "latency": "s",
    "inertia_scale": "",
}
#: Prior (nominal) values, kept for a parameter the logs do not excite: the map as it is, the flight
#: path's default motor lag (``FlightOptions.motor_time_constant``), no drag, the model's inertia; the
#: latency's prior is the logs' own ``flight.link_latency`` (0 for a calibration log).
PRIOR = {
    "thrust_scale": 1.0,
    "motor_time_constant": 0.07,
    "drag_xy": 0.0,
    "drag_z": 0.0,
    "latency": 0.0,
    "inertia_scale": 1.0,
}
#: Largest standard deviation at which an estimate counts as excited: thrust scale 1 %, the motor lag
#: 10 ms (the resolution issue 15 asks for), drag a third of the Crazyflie 2.x drag coefficients of
#: ``crazympc.sim.realism.CRAZYFLIE_LINEAR_DRAG``, the one-way latency 2.5 ms (an eighth of a 50 Hz
#: period), the inertia scale 10 % (a third of the +-30 % spread of issue 15's vehicle grid; the
#: attitude response moves with the motor lag and the latency too, whose uncertainties the inertia
#: scale inherits: docs/flying.md, "Identification").
RESOLUTION = {
    "thrust_scale": 0.01,
    "motor_time_constant": 0.01,
    "drag_xy": 0.005,
    "drag_z": 0.005,
    "latency": 0.0025,
    "inertia_scale": 0.1,
}
_LOWER = np.array([0.2, 0.0, -0.5, -0.5, 0.0])
_UPPER = np.array([5.0, 0.5, 0.5, 0.5, 0.05])
_GRID = 0.001  # s, the integration grid
MIN_HEIGHT = 0.03  # m: samples below this may touch the ground, which the model does not have


@dataclass(frozen=True)
class Estimate:
    """One parameter's outcome.

    Attributes:
        name, unit: Which parameter.
        value: The estimate, or the prior when not excited.
        std: Its standard deviation (for a parameter not excited: the one the fit had with it free).
        excited: Whether the logs determine it within :data:`RESOLUTION`.
        prior: The prior (nominal) value.
        note: Why it is not excited, when the logs say so plainly (e.g. no attitude steps).
    """

    name: str
    unit: str
    value: float
    std: float
    excited: bool
    prior: float
    note: str = ""

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.excited:
            return f"{self.name} = {self.value:.4g} +- {self.std:.2g}{unit}"
        why = self.note or f"std {self.std:.2g}{unit} > {RESOLUTION[self.name]:g}"
        return f"{self.name}: not excited ({why}); kept {self.value:g}"


@dataclass(frozen=True)
class IdentificationResult:
    """What :func:`identify` found.

    Attributes:
        estimates: Per parameter name (:data:`NAMES`, without the latency when it was given, and
            ``inertia_scale``).
        residual_rms: RMS of the velocity-change residual, m/s.
        pairs: Number of sample pairs fitted.
        fisher_eigenvalues: Eigenvalues of the scaled Fisher information ``J_s^T J_s / s^2`` of the
            translational fit (each column scaled by the parameter's resolution), smallest first: a
            parameter direction with an eigenvalue below 1 is not determined within its resolution.
        logs: The logs' paths.
        uri: The vehicle's URI from the first log's header.
        hover_command: The base command that holds the model's weight on this vehicle, from the thrust
            scale and the first log's map.
        model_mass: The model's mass the thrust scale refers to, kg.
        latency_given: The latency used when it was given rather than estimated, s.
        attitude_windows: Attitude excitations the inertia was fitted to.
        attitude_timing: The latency that aligned them, fitted with the inertia, s (``None``: no
            windows; it may be below zero, :mod:`crazympc.crazyflie.identify_attitude`).
    """

    estimates: dict[str, Estimate]
    residual_rms: float
    pairs: int
    fisher_eigenvalues: tuple[float, ...]
    logs: tuple[str, ...]
    uri: str
    hover_command: float
    model_mass: float
    latency_given: float | None = None
    attitude_windows: int = 0
    attitude_timing: float | None = None

    @property
    def not_excited(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.estimates.items() if not e.excited)

    def report(self) -> str:
        lines = [f"identified from {len(self.logs)} log(s), {self.pairs} sample pairs, residual RMS "]
        lines[0] += f"{1e3 * self.residual_rms:.1f} mm/s per pair"
        lines += [f"  {e.describe()}" for e in self.estimates.values()]
        if self.latency_given is not None:
            lines.append(f"  latency: given, {1e3 * self.latency_given:g} ms (not estimated)")
        if self.attitude_timing is not None:
            lines.append(f"  attitude windows: {self.attitude_windows}, timed at {1e3 * self.attitude_timing:.2f} ms")
        lines.append(f"  hover command for {self.model_mass:g} kg: {self.hover_command:.0f}")
        return "\n".join(lines)


@dataclass(frozen=True)
class _Series:
    """One log reduced to what the translational residual needs (times as in :mod:`.identify_log`)."""

    data: LogData
    f_cmd: np.ndarray  # the setpoints' nominal total forces (m,), N
    v: np.ndarray  # world velocities (n, 3)
    b3: np.ndarray  # thrust axes (n, 3)
    pairs: np.ndarray  # indices i of airborne pairs (i, i + 1)
    t_grid: np.ndarray  # the fine grid, covering every latency within the bounds, s


def _series(data: LogData) -> _Series:
    """The command history and the airborne state samples of one log."""
    xs = data.x
    R = np.array([rotation_matrix(xi[STATE.q] / np.linalg.norm(xi[STATE.q])) for xi in xs])
    v = np.einsum("nij,nj->ni", R, xs[:, STATE.v])
    airborne = xs[:, 2] > MIN_HEIGHT
    pairs = np.flatnonzero(airborne[:-1] & airborne[1:] & (np.diff(data.t_arrived) < 0.1))
    f_cmd = np.array([data.thrust_map.force(float(c)) for c in data.setpoints[:, 3]])
    margin = float(_UPPER[4]) + 2 * _GRID
    t0 = min(data.t_sent[0], data.t_arrived[0]) - margin
    t_grid = np.arange(t0, data.t_arrived[-1] + margin, _GRID)
    return _Series(data, f_cmd, v, R[:, :, 2], pairs, t_grid)


def _commanded(sr: _Series, latency: float) -> np.ndarray:
    """The nominal force commanded over each grid step (its mean over the step, each setpoint held
    from ``t_sent + latency`` until the next), N: continuous in the latency."""
    t = np.r_[sr.t_grid[0] - 1.0, sr.data.t_sent + latency, sr.t_grid[-1] + 1.0]
    f = np.r_[0.0, sr.f_cmd]
    integral = np.r_[0.0, np.cumsum(f * np.diff(t))]
    edges = np.r_[sr.t_grid, sr.t_grid[-1] + _GRID]
    return np.diff(np.interp(edges, t, integral)) / _GRID


def _lagged(f_nom: np.ndarray, tau: float) -> np.ndarray:
    """The rotors' total force through the first-order lag (exact for a command held over each step)."""
    if tau <= 1e-6:
        return f_nom
    a = math.exp(-_GRID / tau)
    y, _ = lfilter([0.0, 1.0 - a], [1.0, -a], f_nom, zi=[a * f_nom[0]])
    return y


def _residual(theta: np.ndarray, series: Sequence[_Series]) -> np.ndarray:
    """Measured minus modelled change of world velocity over every airborne sample pair (m/s)."""
    k, tau, d_xy, d_z, latency = theta
    out = []
    for sr in series:
        mass, gravity = sr.data.params.mass, sr.data.params.gravity
        y = _lagged(_commanded(sr, latency), tau)
        s = sr.data.t_arrived - latency  # when the samples were measured
        b3 = np.column_stack([np.interp(sr.t_grid, s, sr.b3[:, j]) for j in range(3)])
        v = np.column_stack([np.interp(sr.t_grid, s, sr.v[:, j]) for j in range(3)])
        a = (k * y / mass)[:, None] * b3 - np.array([d_xy, d_xy, d_z]) * v / mass
        a[:, 2] -= gravity
        A = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (a[1:] + a[:-1]) * _GRID, axis=0)])
        A_s = np.column_stack([np.interp(s, sr.t_grid, A[:, j]) for j in range(3)])
        i = sr.pairs
        out.append(((sr.v[i + 1] - sr.v[i]) - (A_s[i + 1] - A_s[i])).ravel())
    return np.concatenate(out)


def _fit(series: Sequence[_Series], free: Sequence[int], theta0: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
    """Least squares over the ``free`` parameters; the full theta, the free ones' deviations and the fit."""
    fixed = theta0.copy()
    free = list(free)

    def fun(z: np.ndarray) -> np.ndarray:
        th = fixed.copy()
        th[free] = z
        return _residual(th, series)

    scale = np.array([RESOLUTION[NAMES[i]] for i in free])
    start = np.clip(theta0[free], _LOWER[free], _UPPER[free])
    sol = least_squares(fun, start, bounds=(_LOWER[free], _UPPER[free]), x_scale=scale, method="trf")
    theta = fixed.copy()
    theta[free] = sol.x
    return theta, _std(sol, scale), sol


def _std(sol: Any, scale: np.ndarray) -> np.ndarray:
    """Standard deviations from ``s^2 (J^T J)^-1`` (J scaled by ``scale`` for the eigen-decomposition):
    a direction the data do not see (eigenvalue 0) gives an infinite deviation to the parameters in it."""
    n, p = sol.fun.size, sol.x.size
    s2 = float(sol.fun @ sol.fun) / max(n - p, 1)
    Js = sol.jac * scale
    lam, V = np.linalg.eigh(Js.T @ Js)
    lam_max = max(float(lam.max()), 1e-300)
    inv = np.where(lam > 1e-12 * lam_max, 1.0 / np.maximum(lam, 1e-300), np.inf)
    with np.errstate(invalid="ignore"):
        var = np.where(V**2 > 1e-12, V**2 * inv, 0.0).sum(axis=1)
    return np.sqrt(s2 * var) * scale


def _translational(
    series: Sequence[_Series], pri: dict[str, float], latency: float | None
) -> tuple[dict[str, Estimate], Any, tuple[float, ...]]:
    """The translational fit: every parameter free (the latency unless given), then those not excited
    fixed at their priors and the rest fitted again; the estimates, the last fit, the Fisher eigenvalues."""
    theta0 = np.array([pri[n] for n in NAMES], dtype=float)
    if latency is not None:
        theta0[4] = latency
    free = [i for i in range(len(NAMES)) if latency is None or NAMES[i] != "latency"]
    theta, std_free, sol = _fit(series, free, theta0)
    res = np.asarray([RESOLUTION[NAMES[i]] for i in free])
    std = np.zeros(len(NAMES))
    std[free] = std_free
    excited = {i: bool(std[i] <= RESOLUTION[NAMES[i]]) for i in free}
    Js = sol.jac * res / math.sqrt(float(sol.fun @ sol.fun) / max(sol.fun.size - len(free), 1))
    eig = tuple(float(e) for e in np.linalg.eigvalsh(Js.T @ Js))
    if not all(excited.values()):
        kept = [i for i in free if excited[i]]
        theta = theta0.copy()
        if kept:
            theta, std[kept], sol = _fit(series, kept, theta0)
    estimates = {
        NAMES[i]: Estimate(NAMES[i], UNITS[NAMES[i]], float(theta[i]), float(std[i]), excited[i], float(theta0[i]))
        for i in free
    }
    return estimates, sol, eig


def _inertia(data: Sequence[LogData], est: dict[str, Estimate], latency: float | None) -> tuple[Estimate, AttitudeFit]:
    """The inertia scale fitted to the attitude steps, with the translational estimates held."""

    def pair(name: str) -> tuple[float, float]:
        e = est.get(name)
        return (float(latency), 0.0) if e is None else (e.value, e.std)

    fit = fit_inertia(data, pair("thrust_scale"), pair("motor_time_constant"), pair("latency"), MIN_HEIGHT)
    prior = PRIOR["inertia_scale"]
    if fit.windows == 0:
        note = f"no attitude steps in the logs (no roll or pitch setpoint changing faster than {STEP_RATE:g} deg/s)"
        return Estimate("inertia_scale", "", prior, math.inf, False, prior, note), fit
    ok = bool(fit.std <= RESOLUTION["inertia_scale"])
    value = fit.value if ok else prior
    return Estimate("inertia_scale", "", float(value), float(fit.std), ok, prior), fit


def identify(
    logs: Sequence[str | Path | FlightLog],
    prior: dict[str, float] | None = None,
    latency: float | None = None,
) -> IdentificationResult:
    """Fit thrust scale, motor lag, drag, latency and inertia scale to flight or calibration logs.

    Args:
        logs: Log paths (or logs already read) of ``fly`` or ``calibrate``; fitted together.
        prior: Values kept for parameters the logs do not excite (default :data:`PRIOR`, the latency's
            the logs' ``flight.link_latency``; the starting values too).
        latency: The one-way transport delay of setpoints and state samples, s, if known: it is then
            not estimated.

    Raises:
        IdentificationError: a log without enough airborne samples.
        ConfigError: a log that cannot be read, an unknown prior, a latency outside [0, 50] ms.
    """
    if not logs:
        raise IdentificationError("identify needs at least one flight log")
    if latency is not None and not (isinstance(latency, (int, float)) and 0.0 <= latency <= float(_UPPER[4])):
        raise ConfigError(f"identify: latency = {latency!r} s must be in [0, {float(_UPPER[4]):g}] s")
    read = [lg if isinstance(lg, FlightLog) else read_flight_log(lg) for lg in logs]
    data = [log_data(lg) for lg in read]
    series = [_series(d) for d in data]
    n_pairs = sum(len(sr.pairs) for sr in series)
    if n_pairs < 10:
        raise IdentificationError(f"the logs hold {n_pairs} airborne sample pairs; at least 10 are needed")
    pri = {**PRIOR, "latency": float(np.mean([d.link_latency for d in data])), **(prior or {})}
    unknown = sorted(set(pri) - set(PRIOR))
    if unknown:
        raise ConfigError(f"identify: unknown prior(s) {unknown}; allowed: {list(PRIOR)}")
    estimates, sol, eig = _translational(series, pri, latency)
    estimates["inertia_scale"], fit = _inertia(data, estimates, latency)
    first = data[0]
    hover = first.thrust_map.hover_command_for(first.params.mass, first.params.gravity)
    return IdentificationResult(
        estimates=estimates,
        residual_rms=float(np.sqrt(np.mean(sol.fun**2))),
        pairs=n_pairs,
        fisher_eigenvalues=eig,
        logs=tuple(str(lg.path) for lg in read),
        uri=str((read[0].header or {}).get("uri", "")),
        hover_command=float(hover / estimates["thrust_scale"].value),
        model_mass=first.params.mass,
        latency_given=None if latency is None else float(latency),
        attitude_windows=fit.windows,
        attitude_timing=fit.timing if fit.windows else None,
    )


def identified_profile(
    result: IdentificationResult, base: VehicleProfile | None = None, name: str | None = None
) -> VehicleProfile:
    """``base`` (e.g. the vehicle's calibration) extended with the identified fields, or a new profile
    whose hover command is the identified one. A latency that was given is not written.

    Raises:
        ConfigError: the identified hover command is outside the firmware's range.
    """
    fields: dict[str, Any] = {"identified_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    fields["identified_from"] = tuple(Path(p).name for p in result.logs)
    fields["not_excited"] = result.not_excited
    for n, e in result.estimates.items():
        fields[n] = round(e.value, 6)
        fields[f"{n}_std"] = round(e.std, 6)
    if base is not None:
        return base.with_values(**fields)
    uri = result.uri or "unknown"
    return VehicleProfile(
        name=name or profile_name(uri),
        uri=uri,
        hover_command=round(result.hover_command, 1),
        model_mass=result.model_mass,
        **fields,
    )
