"""The simulated vehicle: the same dynamics as the controller, integrated more accurately.

The plant runs at its own step ``dt`` (default 1 ms, ten or fifty times finer than the controller)
with RK4 or CVODES, renormalises the quaternion after every step, and holds the input constant
over each control period. A control period must be an integer multiple of ``dt``.

Realism options (:class:`crazympc.sim.realism.PlantRealism`, all off by default) make the plant
differ from the controller's model: a parameter mismatch (a scaled parameter set), first-order
motor lag (four motor-speed states inside the plant; the 13-state interface is unchanged), linear
body drag driven by the air-relative velocity (constant wind plus gusts), and the onboard PID path
(:mod:`crazympc.sim.onboard`, handed in through the :class:`Onboard` protocol).
:meth:`Plant.simulate` integrates the rigid body alone; a run with internal states (motor speeds,
gusts, the firmware) is a :class:`PlantRun` from :meth:`Plant.start`.
With every option off a :class:`PlantRun` makes exactly the calls :meth:`Plant.simulate` makes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from itertools import pairwise
from typing import Any, Protocol

import casadi as ca
import numpy as np

from crazympc.dynamics import STATE, Dynamics, InputModel, quat_rotation
from crazympc.errors import ConfigError
from crazympc.integrators import rk4
from crazympc.sim.realism import CommandPath, GustFilter, PlantRealism, latency_steps, scaled_params
from crazympc.sim.timing import steps_per_period

__all__ = ["Onboard", "Plant", "PlantConfig", "PlantIntegrator", "PlantKind", "PlantRun", "steps_per_period"]


class PlantKind(StrEnum):
    """What produces the next state of a closed loop."""

    INTEGRATOR = "integrator"  # this module's plant: the dynamics integrated more finely than the model
    PREDICTION = "prediction"  # no plant: the controller's own prediction (crazympc.sim.prediction)


class PlantIntegrator(StrEnum):
    """How the plant integrates the dynamics."""

    RK4 = "rk4"
    CVODES = "cvodes"


@dataclass(frozen=True)
class PlantConfig:
    """Plant settings.

    Attributes:
        dt: Plant integration step, s.
        integrator: ``rk4`` (fixed step ``dt``) or ``cvodes`` (adaptive, tolerances below,
            renormalised every ``dt``).
        rtol, atol: CVODES tolerances.
    """

    dt: float = 0.001
    integrator: PlantIntegrator = PlantIntegrator.RK4
    rtol: float = 1e-10
    atol: float = 1e-12

    def __post_init__(self) -> None:
        try:  # a plain "rk4" must not fall through to the CVODES branch
            object.__setattr__(self, "integrator", PlantIntegrator(self.integrator))
        except ValueError:
            raise ConfigError(
                f"plant.integrator must be one of {[i.value for i in PlantIntegrator]}, got {self.integrator!r}"
            ) from None


class Plant:
    """Simulated Crazyflie.

    Args:
        dynamics: The nominal dynamics of the plant (its parameter set may differ from the
            controller's); the realism's scale factors are applied on top of it.
        config: Plant settings.
        realism: Realism options (default: all off).

    Attributes:
        nominal_dynamics: ``dynamics`` as given.
        dynamics: The plant's rigid body: ``dynamics`` with the realism's scaled parameter set.
        realism: The options.
        latency_steps: The realism's latency in plant steps.
        extended: Whether the plant needs its extended model (motor lag, drag, or a thrust mismatch
            under the rotor-thrust input model) instead of ``dynamics.f``.
        nx: Size of the plant's internal state (13, or 17 with motor lag).

    Raises:
        ConfigError: a non-positive ``dt``, a latency that is not a multiple of ``dt``, or a scaled
            parameter set that is not physical.
    """

    def __init__(self, dynamics: Dynamics, config: PlantConfig | None = None, realism: PlantRealism | None = None):
        self.config = config or PlantConfig()
        self.realism = realism or PlantRealism()
        if not self.config.dt > 0:
            raise ConfigError(f"plant.dt must be positive, got {self.config.dt!r}")
        self.realism.check(self.config.dt, dynamics.params)
        self.latency_steps = latency_steps(self.realism.latency, self.config.dt)
        self.nominal_dynamics = dynamics
        if self.realism.mismatched:
            dynamics = Dynamics(scaled_params(dynamics.params, self.realism), dynamics.input_model)
        self.dynamics = dynamics
        r = self.realism
        thrust_input = dynamics.input_model is InputModel.MOTOR_THRUST_N
        self.extended = r.has_motor_lag or r.has_drag or (thrust_input and r.thrust_scale != 1.0)
        self.nx = STATE.size + (4 if r.has_motor_lag else 0)
        self._step = self._build_step(dynamics.f)
        self._period_fns: dict[int, ca.Function] = {}
        if self.extended:
            self.f_extended = self._build_extended()
            x, p = ca.SX.sym("x", self.nx), ca.SX.sym("p", 7)
            packed = ca.Function("f_plant_packed", [x, p], [self.f_extended(x, p[:4], p[4:])])
            self._ext_step = self._build_step(packed)
        self._ext_fns: dict[int, ca.Function] = {}

    def _build_step(self, f: ca.Function) -> ca.Function:
        """One plant step of ``f(x, u)`` (RK4 or CVODES), quaternion renormalised."""
        cfg = self.config
        x = ca.SX.sym("x", f.size1_in(0))
        u = ca.SX.sym("u", f.size1_in(1))
        if cfg.integrator is PlantIntegrator.RK4:
            xf = rk4(f, cfg.dt)(x, u)
        else:
            ode = {"x": x, "p": u, "ode": f(x, u)}
            intg = ca.integrator("plant", "cvodes", ode, 0.0, cfg.dt, {"reltol": cfg.rtol, "abstol": cfg.atol})
            xm, um = ca.MX.sym("x", f.size1_in(0)), ca.MX.sym("u", f.size1_in(1))
            xf_m = intg(x0=xm, p=um)["xf"]
            q = xf_m[STATE.q]
            xf_m = ca.vertcat(xf_m[STATE.p], q / ca.norm_2(q), xf_m[STATE.v.start :])
            return ca.Function("plant_step", [xm, um], [xf_m], ["x", "u"], ["xf"])
        q = xf[STATE.q]
        xf = ca.vertcat(xf[STATE.p], q / ca.norm_2(q), xf[STATE.v.start :])
        return ca.Function("plant_step", [x, u], [xf], ["x", "u"], ["xf"])

    def _build_extended(self) -> ca.Function:
        """``f_plant(x, u, wind) -> xdot``: the rigid body driven by the rotor model, plus drag.

        Rotor model: the command sets a motor speed (krpm: the input itself; rotor thrust in N: the
        speed at which the *nominal* rotor gives that thrust, ``sqrt(u / Ct_nominal)``), the motor
        follows it with the lag ``motor_tau`` (if on), and the rotor gives ``Ct_plant * Omega^2``.
        Drag: ``-drag * (v - R(q)^T wind) / m`` added to the body acceleration.
        """
        r, prm = self.realism, self.dynamics.params
        ct_nominal = self.nominal_dynamics.params.thrust_coefficient
        rigid = Dynamics(prm, InputModel.MOTOR_THRUST_N)
        krpm = self.dynamics.input_model is InputModel.MOTOR_SPEED_KRPM
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", 4)
        wind = ca.SX.sym("wind", 3)
        if r.has_motor_lag:
            speed_cmd = u if krpm else ca.sqrt(ca.fmax(u, 0.0) / ct_nominal)
            omega = x[STATE.size :]
            forces = prm.thrust_coefficient * omega**2
        else:
            forces = prm.thrust_coefficient * u**2 if krpm else (prm.thrust_coefficient / ct_nominal) * u
        xdot = rigid.f(x[: STATE.size], forces)
        if r.has_drag:
            v_air = x[STATE.v] - ca.mtimes(quat_rotation(x[STATE.q]).T, wind)
            a_drag = -ca.DM(r.drag) * v_air / prm.mass
            xdot = xdot + ca.vertcat(ca.DM.zeros(STATE.v.start), a_drag, ca.DM.zeros(3))
        if r.has_motor_lag:
            xdot = ca.vertcat(xdot, (speed_cmd - omega) / r.motor_tau)
        return ca.Function("f_plant", [x, u, wind], [xdot], ["x", "u", "wind"], ["xdot"])

    def _period_fn(self, n: int) -> ca.Function:
        fn = self._period_fns.get(n)
        if fn is None:
            acc = self._step.mapaccum("plant_period", n)
            x = ca.MX.sym("x", self.dynamics.nx)
            u = ca.MX.sym("u", self.dynamics.nu)
            traj = acc(x, ca.repmat(u, 1, n))
            fn = ca.Function("plant_period", [x, u], [traj[:, -1]], ["x", "u"], ["xf"])
            self._period_fns[n] = fn
        return fn

    def _ext_fn(self, n: int) -> ca.Function:
        """``n`` steps of the extended model with per-step inputs and winds ``P`` (7, n)."""
        fn = self._ext_fns.get(n)
        if fn is None:
            acc = self._ext_step.mapaccum("plant_period_ext", n)
            x = ca.MX.sym("x", self.nx)
            P = ca.MX.sym("P", 7, n)
            fn = ca.Function("plant_period_ext", [x, P], [acc(x, P)[:, -1]], ["x", "P"], ["xf"])
            self._ext_fns[n] = fn
        return fn

    def _require_rigid(self) -> None:
        if self.extended:
            raise ConfigError(
                f"this plant has internal states or drag ({', '.join(self.realism.active())}): "
                f"simulate it with Plant.start(...).advance(...)"
            )

    def simulate(self, x: np.ndarray, u: np.ndarray, duration: float) -> np.ndarray:
        """State (13,) after holding input ``u`` for ``duration`` s (an integer multiple of dt).

        Raises:
            ConfigError: ``duration`` is not a multiple of ``dt``, or the plant is :attr:`extended`.
        """
        n = steps_per_period(duration, self.config.dt, "simulated duration")
        return self.simulate_steps(x, u, n)

    def simulate_steps(self, x: np.ndarray, u: np.ndarray, n: int) -> np.ndarray:
        """State (13,) after holding input ``u`` for ``n`` plant steps.

        Raises:
            ConfigError: the plant is :attr:`extended`.
        """
        self._require_rigid()
        return np.asarray(self._period_fn(n)(x, u)).ravel()

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State (13,) after one plant step ``dt``.

        Raises:
            ConfigError: the plant is :attr:`extended`.
        """
        self._require_rigid()
        return np.asarray(self._step(x, u)).ravel()

    def start(
        self, x0: np.ndarray, rng: np.random.Generator, initial_command: Any, onboard: Onboard | None = None
    ) -> PlantRun:
        """Begin a run at the true state ``x0`` (13,).

        Args:
            x0: Initial state (13,); the motors (with lag) start in steady state for ``initial_command``.
            rng: The run's random generator (gusts draw from it).
            initial_command: What drives the plant until the first command arrives: an input (4,)
                for ``command_path = motors``, a :class:`crazympc.setpoint.RpytSetpoint` for
                ``setpoints``.
            onboard: For ``command_path = setpoints``, what turns the setpoints into plant inputs
                (:class:`crazympc.sim.onboard.OnboardFirmware`, built by the caller that chose the
                path); None for ``motors``.

        Raises:
            ConfigError: ``x0`` is not 13 finite numbers, or an onboard controller missing for
                ``setpoints`` or given for ``motors``.
        """
        setpoints = self.realism.command_path is CommandPath.SETPOINTS
        if setpoints and onboard is None:
            raise ConfigError(
                "plant.command_path = 'setpoints' needs an onboard controller: "
                "Plant.start(..., onboard=OnboardFirmware(plant.nominal_dynamics, plant.config.dt))"
            )
        if not setpoints and onboard is not None:
            raise ConfigError("plant.command_path = 'motors' drives the motors directly: pass no onboard controller")
        return PlantRun(self, x0, rng, initial_command, onboard)


class Onboard(Protocol):
    """What sits between the radio and the motors (:class:`crazympc.sim.onboard.OnboardFirmware`)."""

    steps_per_tick: int

    def boot(self, x: np.ndarray, command: Any) -> np.ndarray:
        """Prepare to fly with ``command``; return the plant input it holds in steady state (4,)."""
        ...

    def deliver(self, command: Any) -> None:
        """A command arrives."""
        ...

    def tick(self, x: np.ndarray) -> np.ndarray:
        """One onboard control period at the true state ``x`` (13,); returns the plant input (4,)."""
        ...


class PlantRun:
    """One run of a :class:`Plant`: the true state plus the plant's internal states.

    Holds the motor speeds (with motor lag), the gust filter and the onboard firmware (setpoints
    path), and the plant input currently applied. Advanced one control period at a time by
    :meth:`advance`, with the commands that arrive during the period.

    Attributes:
        plant: The plant.
        index: Plant steps done since the start.
    """

    def __init__(
        self,
        plant: Plant,
        x0: np.ndarray,
        rng: np.random.Generator,
        initial_command: Any,
        onboard: Onboard | None = None,
    ):
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (STATE.size,) or not np.isfinite(x0).all():
            raise ConfigError(f"initial state must be 13 finite numbers, got {x0.tolist()}")
        self.plant = plant
        self.index = 0
        self._onboard = onboard
        r = plant.realism
        self._wind = np.asarray(r.wind, dtype=float)
        self._gusts = GustFilter(r.gust_std, r.gust_tau, plant.config.dt, rng) if r.has_gusts else None
        self._u = np.asarray(initial_command if onboard is None else onboard.boot(x0, initial_command), dtype=float)
        self._xe = x0.copy()
        if r.has_motor_lag:
            self._xe = np.concatenate([x0, self._speed_of(self._u)])

    def _speed_of(self, u: np.ndarray) -> np.ndarray:
        """Steady motor speed (krpm) of a plant input (4,)."""
        if self.plant.dynamics.input_model is InputModel.MOTOR_SPEED_KRPM:
            return np.asarray(u, dtype=float).copy()
        ct = self.plant.nominal_dynamics.params.thrust_coefficient
        return np.sqrt(np.maximum(np.asarray(u, dtype=float), 0.0) / ct)

    @property
    def x(self) -> np.ndarray:
        """The true rigid-body state (13,)."""
        return self._xe[: STATE.size].copy()

    @property
    def motor_speeds(self) -> np.ndarray | None:
        """The motor speeds (4,) krpm with motor lag, else None."""
        return self._xe[STATE.size :].copy() if self.plant.realism.has_motor_lag else None

    @property
    def applied_input(self) -> np.ndarray:
        """The plant input (4,) currently applied (the motor command), in the dynamics' input unit."""
        return self._u.copy()

    def advance(self, n: int, events: Sequence[tuple[int, Any]] = ()) -> np.ndarray:
        """Advance ``n`` plant steps; returns the true state (13,).

        Args:
            n: Plant steps (one control period).
            events: ``(offset, command)`` pairs, ``0 <= offset < n``: the command arrives after
                ``offset`` steps (motors path: the applied input switches to it; setpoints path: the
                firmware receives it and uses it from its next 2 ms tick on).
        """
        onboard = self._onboard
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError(f"a plant run advances by a positive whole number of steps, got {n!r}")
        breaks = {0, n}
        for off, _ in events:
            if not 0 <= off < n:
                raise ConfigError(f"command arrival offset {off} is outside the period of {n} plant steps")
            breaks.add(off)
        if onboard is not None:
            m = onboard.steps_per_tick
            first = (-self.index) % m
            breaks.update(range(first, n, m))
        winds = None
        if self._gusts is not None:
            winds = self._wind + self._gusts.sample(n)
        points = sorted(breaks)
        pending = sorted(events, key=lambda e: e[0])
        j = 0
        for a, b in pairwise(points):
            while j < len(pending) and pending[j][0] == a:
                cmd = pending[j][1]
                if onboard is None:
                    self._u = np.asarray(cmd, dtype=float)
                else:
                    onboard.deliver(cmd)
                j += 1
            if onboard is not None and (self.index + a) % onboard.steps_per_tick == 0:
                self._u = np.asarray(onboard.tick(self._xe[: STATE.size]), dtype=float)
            self._xe = self._integrate(self._u, a, b, winds)
        self.index += n
        return self.x

    def _integrate(self, u: np.ndarray, a: int, b: int, winds: np.ndarray | None) -> np.ndarray:
        plant = self.plant
        if not plant.extended:
            return np.asarray(plant._period_fn(b - a)(self._xe, u)).ravel()
        n = b - a
        W = np.repeat(self._wind[:, None], n, axis=1) if winds is None else winds[a:b].T
        P = np.vstack([np.repeat(u[:, None], n, axis=1), W])
        return np.asarray(plant._ext_fn(n)(self._xe, P)).ravel()
