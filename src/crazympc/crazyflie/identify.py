"""Identify the vehicle's thrust scale, motor time constant and drag from flight logs.

The model is the translational part of the project's rigid body (:mod:`crazympc.dynamics`) driven by
the thrust the firmware makes of each setpoint sent:

* the setpoint's base thrust command becomes the nominal total force ``F_nom`` of the flight's own
  thrust map (:class:`crazympc.setpoint.ThrustMap`, the one in the log's header; the legacy mixer's
  roll, pitch and yaw terms cancel in the sum of the four motors);
* the rotors follow with a first-order lag ``tau`` (exact zero-order-hold discretisation on a 1 ms
  grid, from the time the setpoint takes effect, ``latency`` after it was sent);
* the world acceleration is ``a = k F_lag b3 / m - g e_z - D v / m``, with ``b3`` the measured thrust
  axis (third column of R(q)), ``m`` the mass of the flight's model, ``v`` the measured world velocity
  and ``D = diag(d_xy, d_xy, d_z)`` a linear drag (N/(m/s), the unit of ``plant.drag``).

``k`` is the thrust scale: the vehicle's force per command over its mass, relative to the map's over
the model's mass (a vehicle 15 % heavier than the model on the model's map has ``k = 1/1.15``).

The residual is, per pair of consecutive airborne state samples, the measured change of world velocity
minus the model's integral of ``a`` between them (three per pair). ``scipy.optimize.least_squares``
fits ``theta = (k, tau, d_xy, d_z)``; the covariance is ``s^2 (J^T J)^-1`` with the residual variance
``s^2 = |r|^2 / (n - p)``. A parameter whose standard deviation exceeds its resolution
(:data:`RESOLUTION`) is not excited by the logs: it is reported as such, fixed at its prior value and
the others are fitted again. The inertia does not enter this model (the logs hold no motor commands
or torques), so it is always reported as not identified.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from crazympc.crazyflie.calibration import VehicleProfile, profile_name
from crazympc.crazyflie.flightlog import FlightLog, read_flight_log
from crazympc.dynamics import STATE, rotation_matrix
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.params import load_params
from crazympc.setpoint import ThrustMap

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

#: The parameters, in the order of ``theta``.
NAMES = ("thrust_scale", "motor_time_constant", "drag_xy", "drag_z")
UNITS = {"thrust_scale": "", "motor_time_constant": "s", "drag_xy": "N/(m/s)", "drag_z": "N/(m/s)"}
#: Prior (nominal) values, kept for a parameter the logs do not excite: the map as it is, the flight
#: path's default motor lag (``FlightOptions.motor_time_constant``), no drag.
PRIOR = {"thrust_scale": 1.0, "motor_time_constant": 0.07, "drag_xy": 0.0, "drag_z": 0.0}
#: Largest standard deviation at which an estimate counts as excited: thrust scale 1 %, the motor lag
#: 10 ms (the resolution issue 15 asks for), drag a third of the Crazyflie 2.x drag coefficients of
#: ``crazympc.sim.realism.CRAZYFLIE_LINEAR_DRAG``.
RESOLUTION = {"thrust_scale": 0.01, "motor_time_constant": 0.01, "drag_xy": 0.005, "drag_z": 0.005}
_LOWER = np.array([0.2, 0.0, -0.5, -0.5])
_UPPER = np.array([5.0, 0.5, 0.5, 0.5])
_GRID = 0.001  # s, the integration grid
MIN_HEIGHT = 0.03  # m: samples below this may touch the ground, which the model does not have


class IdentificationError(CrazyMpcError, ValueError):
    """The logs cannot be identified from (no airborne samples, unreadable setpoints)."""


@dataclass(frozen=True)
class Estimate:
    """One parameter's outcome.

    Attributes:
        name, unit: Which parameter.
        value: The estimate, or the prior when not excited.
        std: Its standard deviation (for a parameter not excited: the one the fit had with it free).
        excited: Whether the logs determine it within :data:`RESOLUTION`.
        prior: The prior (nominal) value.
    """

    name: str
    unit: str
    value: float
    std: float
    excited: bool
    prior: float

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.excited:
            return f"{self.name} = {self.value:.4g} +- {self.std:.2g}{unit}"
        return f"{self.name}: not excited (std {self.std:.2g}{unit} > {RESOLUTION[self.name]:g}); kept {self.value:g}"


@dataclass(frozen=True)
class IdentificationResult:
    """What :func:`identify` found.

    Attributes:
        estimates: Per parameter name.
        residual_rms: RMS of the velocity-change residual, m/s.
        pairs: Number of sample pairs fitted.
        fisher_eigenvalues: Eigenvalues of the scaled Fisher information ``J_s^T J_s / s^2`` (each column
            scaled by the parameter's resolution), smallest first: a parameter direction with an
            eigenvalue below 1 is not determined within its resolution.
        logs: The logs' paths.
        uri: The vehicle's URI from the first log's header.
        hover_command: The base command that holds the model's weight on this vehicle, from the thrust
            scale and the first log's map.
        model_mass: The model's mass the thrust scale refers to, kg.
    """

    estimates: dict[str, Estimate]
    residual_rms: float
    pairs: int
    fisher_eigenvalues: tuple[float, ...]
    logs: tuple[str, ...]
    uri: str
    hover_command: float
    model_mass: float
    inertia: str = field(default="not identified: the logs hold no motor commands or torques")

    @property
    def not_excited(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.estimates.items() if not e.excited)

    def report(self) -> str:
        lines = [f"identified from {len(self.logs)} log(s), {self.pairs} sample pairs, residual RMS "]
        lines[0] += f"{1e3 * self.residual_rms:.1f} mm/s per pair"
        lines += [f"  {e.describe()}" for e in self.estimates.values()]
        lines.append(f"  inertia: {self.inertia}")
        lines.append(f"  hover command for {self.model_mass:g} kg: {self.hover_command:.0f}")
        return "\n".join(lines)


@dataclass(frozen=True)
class _Series:
    """One log reduced to what the residual needs."""

    t_grid: np.ndarray  # fine grid, s
    f_nom: np.ndarray  # nominal force commanded at each grid time, N
    mass: float
    gravity: float
    s: np.ndarray  # state sample times (n,)
    v: np.ndarray  # world velocities (n, 3)
    b3: np.ndarray  # thrust axes (n, 3)
    pairs: np.ndarray  # indices i of airborne pairs (i, i + 1)
    thrust_map: ThrustMap


def _header_map_and_mass(log: FlightLog) -> tuple[ThrustMap, float, float]:
    """The thrust map the flight sent its commands with and the mass and gravity of its model."""
    h = log.header or {}
    tm = h.get("thrust_map")
    try:
        if isinstance(tm, dict):
            thrust_map = ThrustMap(**tm)
        else:
            thrust_map = ThrustMap(h.get("preset") or "fw_2025_09")
        if "model_mass" in h:
            return thrust_map, float(h["model_mass"]), float(h.get("gravity", 9.81))
        cfg = h.get("config") or {}
        params = load_params((cfg.get("params") or {}).get("set", "seed_corrected"))
    except (TypeError, ValueError) as exc:
        raise IdentificationError(f"flight log {str(log.path)!r}: header unreadable: {exc}") from None
    return thrust_map, params.mass, params.gravity


def _series(log: FlightLog, latency: float | None) -> _Series:
    """The command history on the fine grid and the airborne state samples of one log."""
    thrust_map, mass, gravity = _header_map_and_mass(log)
    opts = (log.header or {}).get("options") or {}
    lat = float(opts.get("link_latency", 0.0) or 0.0) if latency is None else float(latency)
    t_cmd, f_cmd, s, x = [], [], [], []
    for c in log.cycles:
        sp = c.get("setpoint")
        if not isinstance(sp, dict) or sp.get("thrust") is None or c.get("t") is None:
            continue
        t_cmd.append(float(c["t"]) + lat)
        f_cmd.append(thrust_map.force(float(sp["thrust"])))
        xm = c.get("x_meas")
        if xm is not None and None not in xm:
            s.append(float(c["t"]) - float(c.get("state_age") or 0.0) - lat)
            x.append(np.asarray(xm, dtype=float))
    if len(x) < 3:
        raise IdentificationError(f"flight log {str(log.path)!r} has fewer than 3 cycles with a state and a setpoint")
    s_arr, idx = np.unique(np.asarray(s), return_index=True)
    xs = np.asarray(x)[idx]
    R = np.array([rotation_matrix(xi[STATE.q] / np.linalg.norm(xi[STATE.q])) for xi in xs])
    v = np.einsum("nij,nj->ni", R, xs[:, STATE.v])
    airborne = xs[:, 2] > MIN_HEIGHT
    pairs = np.flatnonzero(airborne[:-1] & airborne[1:] & (np.diff(s_arr) < 0.1))
    t0 = min(t_cmd[0], s_arr[0])
    t_grid = np.arange(t0, s_arr[-1] + _GRID, _GRID)
    k = np.searchsorted(np.asarray(t_cmd), t_grid + 1e-9, side="right") - 1
    f_nom = np.where(k >= 0, np.asarray(f_cmd)[np.clip(k, 0, None)], 0.0)
    return _Series(t_grid, f_nom, mass, gravity, s_arr, v, R[:, :, 2], pairs, thrust_map)


def _lagged(f_nom: np.ndarray, tau: float) -> np.ndarray:
    """The rotors' total force through the first-order lag (exact for a command held over each step)."""
    if tau <= 1e-6:
        return f_nom
    a = math.exp(-_GRID / tau)
    y, _ = lfilter([0.0, 1.0 - a], [1.0, -a], f_nom, zi=[a * f_nom[0]])
    return y


def _residual(theta: np.ndarray, series: Sequence[_Series]) -> np.ndarray:
    """Measured minus modelled change of world velocity over every airborne sample pair (m/s)."""
    k, tau, d_xy, d_z = theta
    out = []
    for sr in series:
        y = _lagged(sr.f_nom, tau)
        b3 = np.column_stack([np.interp(sr.t_grid, sr.s, sr.b3[:, j]) for j in range(3)])
        v = np.column_stack([np.interp(sr.t_grid, sr.s, sr.v[:, j]) for j in range(3)])
        a = (k * y / sr.mass)[:, None] * b3 - np.array([d_xy, d_xy, d_z]) * v / sr.mass
        a[:, 2] -= sr.gravity
        A = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (a[1:] + a[:-1]) * _GRID, axis=0)])
        A_s = np.column_stack([np.interp(sr.s, sr.t_grid, A[:, j]) for j in range(3)])
        i = sr.pairs
        out.append(((sr.v[i + 1] - sr.v[i]) - (A_s[i + 1] - A_s[i])).ravel())
    return np.concatenate(out)


def _fit(series: Sequence[_Series], free: Sequence[int], theta0: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
    """Least squares over the ``free`` parameters; the full theta, the free ones' deviations and the fit."""
    fixed = theta0.copy()

    def fun(z: np.ndarray) -> np.ndarray:
        th = fixed.copy()
        th[list(free)] = z
        return _residual(th, series)

    scale = np.array([RESOLUTION[NAMES[i]] for i in free])
    sol = least_squares(
        fun, theta0[list(free)], bounds=(_LOWER[list(free)], _UPPER[list(free)]), x_scale=scale, method="trf"
    )
    theta = fixed.copy()
    theta[list(free)] = sol.x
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


def identify(
    logs: Sequence[str | Path | FlightLog],
    prior: dict[str, float] | None = None,
    latency: float | None = None,
) -> IdentificationResult:
    """Fit thrust scale, motor lag and drag to one or more flight or calibration logs.

    Args:
        logs: Log paths (or logs already read) of ``fly`` or ``calibrate``; fitted together.
        prior: Values kept for parameters the logs do not excite (default :data:`PRIOR`; the motor lag's
            starting value too).
        latency: One-way transport delay of setpoints and state samples, s (default: each log's
            ``flight.link_latency``, 0 for a calibration log).

    Raises:
        IdentificationError: a log without enough airborne samples.
        ConfigError: a log that cannot be read.
    """
    if not logs:
        raise IdentificationError("identify needs at least one flight log")
    read = [lg if isinstance(lg, FlightLog) else read_flight_log(lg) for lg in logs]
    series = [_series(lg, latency) for lg in read]
    n_pairs = sum(len(sr.pairs) for sr in series)
    if n_pairs < 10:
        raise IdentificationError(f"the logs hold {n_pairs} airborne sample pairs; at least 10 are needed")
    pri = {**PRIOR, **(prior or {})}
    unknown = sorted(set(pri) - set(NAMES))
    if unknown:
        raise ConfigError(f"identify: unknown prior(s) {unknown}; allowed: {list(NAMES)}")
    theta0 = np.array([pri[n] for n in NAMES], dtype=float)
    theta, std_all, sol = _fit(series, range(len(NAMES)), theta0)
    res = np.asarray([RESOLUTION[n] for n in NAMES])
    excited = std_all <= res
    Js = sol.jac * res / math.sqrt(float(sol.fun @ sol.fun) / max(sol.fun.size - len(NAMES), 1))
    eig = tuple(float(e) for e in np.linalg.eigvalsh(Js.T @ Js))
    std = std_all.copy()
    if not excited.all():
        free = [i for i in range(len(NAMES)) if excited[i]]
        theta = theta0.copy()
        if free:
            start = theta0.copy()
            theta, std[free], sol = _fit(series, free, start)
    estimates = {
        n: Estimate(n, UNITS[n], float(theta[i]), float(std[i]), bool(excited[i]), float(pri[n]))
        for i, n in enumerate(NAMES)
    }
    first = series[0]
    hover = first.thrust_map.hover_command_for(first.mass, first.gravity) / estimates["thrust_scale"].value
    return IdentificationResult(
        estimates=estimates,
        residual_rms=float(np.sqrt(np.mean(sol.fun**2))),
        pairs=n_pairs,
        fisher_eigenvalues=eig,
        logs=tuple(str(lg.path) for lg in read),
        uri=str((read[0].header or {}).get("uri", "")),
        hover_command=float(hover),
        model_mass=first.mass,
    )


def identified_profile(
    result: IdentificationResult, base: VehicleProfile | None = None, name: str | None = None
) -> VehicleProfile:
    """``base`` (e.g. the vehicle's calibration) extended with the identified fields, or a new profile
    whose hover command is the identified one.

    Raises:
        ConfigError: the identified hover command is outside the firmware's range.
    """
    est = result.estimates
    fields: dict[str, Any] = {"identified_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    fields["identified_from"] = tuple(Path(p).name for p in result.logs)
    fields["not_excited"] = result.not_excited
    for n in NAMES:
        fields[n] = round(est[n].value, 6)
        fields[f"{n}_std"] = round(est[n].std, 6)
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
