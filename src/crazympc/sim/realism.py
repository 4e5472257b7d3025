"""Plant realism options: what a real Crazyflie does that the controller's model does not.

Every option is off by default, and with every option off the plant is exactly the nominal one
(the same CasADi functions, the same calls: bit-for-bit the same trajectories). The options:

============== ============================================================ =====================
option         meaning                                                      unit
============== ============================================================ =====================
motor_tau      first-order lag of each motor speed (adds 4 plant states)   s
drag           linear body-frame drag coefficients (x, y, z)                N/(m/s)
latency        measurement -> input delay (whole periods and fractions)     s
noise_std      std of the estimate (position, velocity, attitude, rates)    m, m/s, rad, rad/s
bias           bias of the estimate (3 each, same order and units)          m, m/s, rad, rad/s
wind           constant wind, world frame                                   m/s
gust_std       gust standard deviation per world axis                       m/s
gust_tau       gust correlation time                                        s
mass_scale,    plant/controller ratio of mass, inertia (all three axes),    -
inertia_scale, rotor thrust coefficient and moment arm
thrust_scale,
arm_scale
command_path   ``motors`` (NMPC motor speeds go to the motors) or           -
               ``setpoints`` (roll/pitch/yaw-rate/thrust through the
               emulated onboard PID cascade, :mod:`crazympc.sim.onboard`)
seed           seed of the one random generator of a run                    -
============== ============================================================ =====================

All randomness of a run (estimate noise, gusts) is drawn from one ``numpy.random.Generator``
seeded by ``seed``: one seed reproduces a run bit for bit.

This module holds the options and the pure pieces (scaled parameter set, state estimate, gust
filter); :class:`crazympc.sim.plant.Plant` integrates, :func:`crazympc.sim.closed_loop.run_closed_loop`
applies the latency and the estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import StrEnum

import numpy as np
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from crazympc.dynamics import STATE
from crazympc.errors import ConfigError
from crazympc.params import QuadParams

#: Linear body-frame drag of a Crazyflie 2.x, N/(m/s), (x, y, z): the drag force is ``-drag * v_air``.
#: Source: the drone-models and crazyflow packages (utiasDSL), about diag(-0.015, -0.015, -0.013) N/(m/s);
#: docs/model.md.
#: Not applied by default; pass it as ``drag``.
CRAZYFLIE_LINEAR_DRAG: tuple[float, float, float] = (0.015, 0.015, 0.013)
#: Motor time constant of the virtual Crazyflie, s (``virtual_cf/vehicle.py``, from the range below).
VIRTUAL_CF_MOTOR_TAU = 0.07
#: Range of motor time constants reported for the Crazyflie, s: about 0.07-0.15 s (rotorpy uses 0.072 s).
MOTOR_TAU_RANGE: tuple[float, float] = (0.07, 0.15)


class CommandPath(StrEnum):
    """How the controller's decision reaches the motors."""

    #: The NMPC's input (motor speeds or rotor thrusts) drives the motors directly.
    MOTORS = "motors"
    #: The NMPC plan becomes a roll/pitch/yaw-rate/thrust setpoint (``setpoint.py``) that the
    #: emulated firmware's attitude and rate PIDs, mixer and thrust map turn into motor commands.
    SETPOINTS = "setpoints"


_ZERO3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PlantRealism:
    """Realism options of the plant, each off by default (see the module docstring for the table).

    Attributes:
        motor_tau: Motor time constant, s: ``Omega_dot = (Omega_cmd - Omega) / motor_tau`` on each
            motor speed (krpm); 0 = motors follow the command at once. Typical 0.07-0.15 s
            (:data:`MOTOR_TAU_RANGE`, model.md).
        drag: Linear drag coefficients along body x, y, z, N/(m/s); force ``-drag * v_air`` in the
            body frame, with ``v_air`` the body velocity relative to the air. Typical
            :data:`CRAZYFLIE_LINEAR_DRAG`.
        latency: Time from a measurement to the moment its input reaches the plant, s; any
            non-negative multiple of the plant step (whole control periods and fractions).
        noise_std: Standard deviation of the estimate the controller sees, per axis:
            (position m, body velocity m/s, attitude rad as a small body-frame rotation, body rates
            rad/s).
        bias: Constant error of that estimate, 12 numbers: position (3) m, body velocity (3) m/s,
            attitude rotation vector (3) rad (body frame), body rates (3) rad/s.
        wind: Constant wind velocity, world frame, m/s (acts only through ``drag``).
        gust_std: Standard deviation of the gust velocity along world x, y, z, m/s: a first-order
            Gauss-Markov process (a Dryden-like filtered white noise) added to ``wind``.
        gust_tau: Correlation time of the gusts, s.
        mass_scale, inertia_scale, thrust_scale, arm_scale: Plant value / controller value of the
            mass, the three principal inertias, the rotor thrust coefficient Ct and the moment arm.
        command_path: :class:`CommandPath`. ``setpoints`` needs ``motor_tau > 0`` (the firmware's
            rate PID oscillates against instantaneous motors).
        seed: Seed of the run's random generator (a non-negative integer).

    Raises:
        ConfigError: a value of the wrong length, not finite, or out of range; the message names
            the key as ``plant.<key>``.
    """

    motor_tau: float = 0.0
    drag: tuple[float, ...] = _ZERO3
    latency: float = 0.0
    noise_std: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    bias: tuple[float, ...] = (0.0,) * 12
    wind: tuple[float, ...] = _ZERO3
    gust_std: tuple[float, ...] = _ZERO3
    gust_tau: float = 1.0
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    thrust_scale: float = 1.0
    arm_scale: float = 1.0
    command_path: CommandPath = CommandPath.MOTORS
    seed: int = 0

    def __post_init__(self) -> None:
        for name, unit in (("motor_tau", "s"), ("latency", "s")):
            _set(self, name, _number(getattr(self, name), name, unit, minimum=0.0))
        _set(self, "gust_tau", _number(self.gust_tau, "gust_tau", "s", minimum=0.0, strict=True))
        for name in ("mass_scale", "inertia_scale", "thrust_scale", "arm_scale"):
            _set(self, name, _number(getattr(self, name), name, "", minimum=0.0, strict=True))
        vectors = {
            "drag": (3, "N/(m/s)", 0.0),
            "noise_std": (4, "(m, m/s, rad, rad/s)", 0.0),
            "bias": (12, "(m, m/s, rad, rad/s)", None),
            "wind": (3, "m/s", None),
            "gust_std": (3, "m/s", 0.0),
        }
        for name, (n, unit, minimum) in vectors.items():
            _set(self, name, _vector(getattr(self, name), name, n, unit, minimum))
        try:
            _set(self, "command_path", CommandPath(self.command_path))
        except ValueError:
            raise ConfigError(
                f"plant.command_path must be one of {[c.value for c in CommandPath]}, got {self.command_path!r}"
            ) from None
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"plant.seed must be a non-negative integer, got {seed!r}")
        if self.command_path is CommandPath.SETPOINTS and self.motor_tau == 0.0:
            raise ConfigError(
                "plant.command_path = 'setpoints' needs plant.motor_tau > 0: the firmware's rate PID "
                "(kd = 2.5 on the measured rate, no filter) is tuned for motors that lag and oscillates "
                f"against instantaneous ones; use e.g. {VIRTUAL_CF_MOTOR_TAU} s, the virtual Crazyflie's value"
            )
        if any(self.wind) and not any(self.drag):
            raise ConfigError(
                f"plant.wind = {list(self.wind)} m/s has no effect without plant.drag (the air-relative "
                f"velocity acts only through the drag force); set plant.drag, e.g. {list(CRAZYFLIE_LINEAR_DRAG)}"
            )
        if any(self.gust_std) and not any(self.drag):
            raise ConfigError(
                f"plant.gust_std = {list(self.gust_std)} m/s has no effect without plant.drag; set plant.drag, "
                f"e.g. {list(CRAZYFLIE_LINEAR_DRAG)}"
            )

    # ---- which parts are on ------------------------------------------------------------------------

    @property
    def has_motor_lag(self) -> bool:
        return self.motor_tau > 0.0

    @property
    def has_drag(self) -> bool:
        return any(d != 0.0 for d in self.drag)

    @property
    def has_gusts(self) -> bool:
        return any(s != 0.0 for s in self.gust_std)

    @property
    def has_estimate_error(self) -> bool:
        return any(s != 0.0 for s in self.noise_std) or any(b != 0.0 for b in self.bias)

    @property
    def mismatched(self) -> bool:
        return any(getattr(self, n) != 1.0 for n in ("mass_scale", "inertia_scale", "thrust_scale", "arm_scale"))

    @property
    def is_nominal(self) -> bool:
        """True when every option is at its default (the seed is irrelevant then)."""
        return all(getattr(self, f.name) == f.default for f in fields(self) if f.name != "seed")

    def active(self) -> list[str]:
        """Names of the options that differ from their defaults (``seed`` excluded)."""
        return [f.name for f in fields(self) if f.name != "seed" and getattr(self, f.name) != f.default]

    def check(self, dt: float, params: QuadParams) -> None:
        """Checks that need the plant step and the parameter set.

        (The ``setpoints`` path also needs ``dt`` to divide the firmware's 2 ms period:
        :func:`crazympc.sim.onboard.check_plant_step`.)

        Raises:
            ConfigError: ``latency`` not a multiple of ``dt``; a scaled parameter set that is not
                physical.
        """
        latency_steps(self.latency, dt)
        scaled_params(params, self)


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def _number(value: object, name: str, unit: str, minimum: float, strict: bool = False) -> float:
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.floating, np.integer))
    ok = ok and math.isfinite(float(value))  # type: ignore[arg-type]
    ok = ok and (float(value) > minimum if strict else float(value) >= minimum)  # type: ignore[arg-type]
    if not ok:
        what = f"> {minimum:g}" if strict else f">= {minimum:g}"
        raise ConfigError(f"plant.{name} must be a finite number {what}{' ' + unit if unit else ''}, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def _vector(value: object, name: str, n: int, unit: str, minimum: float | None) -> tuple[float, ...]:
    try:
        items = list(value)  # type: ignore[call-overload]
    except TypeError:
        raise ConfigError(f"plant.{name} must be a list of {n} numbers {unit}, got {value!r}") from None
    if len(items) != n:
        raise ConfigError(f"plant.{name} must have {n} entries {unit}, got {len(items)}: {items}")
    out = []
    for i, v in enumerate(items):
        ok = not isinstance(v, bool) and isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v)
        if not ok or (minimum is not None and v < minimum):
            what = "a finite number" if minimum is None else f"a finite number >= {minimum:g}"
            raise ConfigError(f"plant.{name}[{i}] must be {what}, got {v!r}")
        out.append(float(v))
    return tuple(out)


def latency_steps(latency: float, dt: float) -> int:
    """The latency as a whole number of plant steps.

    Raises:
        ConfigError: ``latency`` is not (within 1e-9) a non-negative integer multiple of ``dt``.
    """
    if not dt > 0:
        raise ConfigError(f"plant.dt must be positive, got {dt!r}")
    n = round(latency / dt)
    if n < 0 or abs(n * dt - latency) > 1e-9 * max(1.0, latency):
        raise ConfigError(
            f"plant.latency = {latency!r} s must be a whole number of plant steps (plant.dt = {dt!r} s): "
            f"the input queue works at plant-step resolution"
        )
    return int(n)


def scaled_params(params: QuadParams, realism: PlantRealism) -> QuadParams:
    """The plant's parameter set: ``params`` with mass, inertias, Ct and arm length scaled.

    The rotor drag-torque coefficient Cd is not scaled. Returns ``params`` itself when every scale is 1.

    Raises:
        ConfigError: the scaled set is not physical (e.g. too heavy to hover), naming the keys.
    """
    if not realism.mismatched:
        return params
    r = realism
    try:
        return params.with_values(
            mass=params.mass * r.mass_scale,
            inertia_xx=params.inertia_xx * r.inertia_scale,
            inertia_yy=params.inertia_yy * r.inertia_scale,
            inertia_zz=params.inertia_zz * r.inertia_scale,
            thrust_coefficient=params.thrust_coefficient * r.thrust_scale,
            arm_length=params.arm_length * r.arm_scale,
        )
    except ConfigError as exc:
        keys = ", ".join(
            f"plant.{n} = {getattr(r, n)!r}"
            for n in ("mass_scale", "inertia_scale", "thrust_scale", "arm_scale")
            if getattr(r, n) != 1.0
        )
        raise ConfigError(f"{keys}: the scaled plant is not physical: {exc}") from None


def estimate_state(x: np.ndarray, realism: PlantRealism, rng: np.random.Generator) -> np.ndarray:
    """The state estimate (13,) the controller sees: the true state plus bias plus Gaussian noise.

    Position, body velocity and body rates get ``bias + std * n`` added per axis. The attitude is
    rotated by the small body-frame rotation vector ``bias + std * n`` (rad), kept in the true
    quaternion's hemisphere. Draws 12 standard normals from ``rng`` per call.
    """
    x = np.asarray(x, dtype=float)
    s_p, s_v, s_a, s_w = realism.noise_std
    b = np.asarray(realism.bias)
    e = rng.standard_normal(12)
    out = x.copy()
    out[STATE.p] = x[STATE.p] + b[0:3] + s_p * e[0:3]
    out[STATE.v] = x[STATE.v] + b[3:6] + s_v * e[3:6]
    out[STATE.w] = x[STATE.w] + b[9:12] + s_w * e[9:12]
    rotvec = b[6:9] + s_a * e[6:9]
    if np.any(rotvec != 0.0):
        q = x[STATE.q]
        rot = Rotation.from_quat(q, scalar_first=True) * Rotation.from_rotvec(rotvec)
        q_est = rot.as_quat(scalar_first=True)
        out[STATE.q] = q_est if float(np.dot(q_est, q)) >= 0.0 else -q_est
    return out


class GustFilter:
    """Gust velocity (world frame, m/s): per axis a first-order Gauss-Markov process.

    ``g[k+1] = a g[k] + std sqrt(1 - a^2) n[k]`` with ``a = exp(-dt / tau)``: the exact sampling of an
    Ornstein-Uhlenbeck process (white noise through a first-order low-pass, the shape of the
    Dryden spectrum's longitudinal component) with stationary standard deviation ``std`` and
    autocorrelation ``exp(-|t| / tau)``. It starts from its stationary distribution.

    Args:
        std: Stationary standard deviation per world axis (3,), m/s.
        tau: Correlation time, s.
        dt: Sample period, s (the plant step; a gust value is held over one step).
        rng: The run's random generator.
    """

    def __init__(self, std: tuple[float, ...], tau: float, dt: float, rng: np.random.Generator):
        self.std = np.asarray(std, dtype=float)
        self.a = math.exp(-dt / tau)
        self._b = self.std * math.sqrt(1.0 - self.a**2)
        self._rng = rng
        self.value = self.std * rng.standard_normal(3)

    def sample(self, n: int) -> np.ndarray:
        """The next ``n`` gust values (n, 3), m/s; draws n x 3 standard normals."""
        e = self._rng.standard_normal((n, 3)) * self._b
        g, _ = lfilter([1.0], [1.0, -self.a], e, axis=0, zi=(self.a * self.value)[None, :])
        self.value = g[-1].copy()
        return g
