"""The physics behind the virtual Crazyflie: the project's dynamics and plant, plus a ground.

:class:`Vehicle` wraps :class:`crazympc.dynamics.Dynamics` (per-motor rotor forces in N,
``InputModel.MOTOR_THRUST_N``) and :class:`crazympc.sim.plant.Plant` (RK4 at ``plant_dt``,
quaternion renormalised); it adds what a vehicle on a desk needs and the model has not:

* a ground at z = 0: the position is clamped to it, downward world velocity is removed, and
  while the rotor thrust is below the weight the vehicle rests there level (yaw kept), without
  velocity or body rates;
* a battery voltage that starts at ``battery_voltage`` and drains in proportion to the thrust;
* optional Gaussian noise on the *logged* state estimate (seeded, off by default); the emulated
  firmware controls on the true state;
* a numerical guard: body rates are clamped at ``max_body_rate`` and a non-finite state (which
  only absurd setpoints could cause) is replaced by the vehicle resting on the ground.

:class:`SimulatedCrazyflie` couples a :class:`Vehicle` to the emulated
:class:`~crazympc.firmware.firmware.Firmware` in 2 ms control steps, without sockets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crazympc.dynamics import STATE, Dynamics, InputModel, euler_to_quat, hover_state, quat_to_euler, rotation_matrix
from crazympc.errors import ConfigError, checked_replace
from crazympc.firmware.firmware import Firmware
from crazympc.firmware.rates import CONTROL_DT
from crazympc.params import QuadParams, load_params
from crazympc.setpoint import (
    FW_2025_02_FULL_SCALE_TOTAL,
    FW_2025_09_THRUST_MAX,
    THRUST_COMMAND_MAX,
    THRUST_COMMAND_MIN,
    ThrustMap,
    ThrustMapPreset,
)
from crazympc.sim.plant import Plant, PlantConfig
from crazympc.sim.timing import steps_per_period


@dataclass(frozen=True)
class VehicleConfig:
    """Everything about the virtual vehicle, independent of any controller's configuration.

    Attributes:
        params: Parameter set name (``seed_corrected``, ``foerster2015``, ``thrust_stand``) or a
            TOML path, read with :func:`crazympc.params.load_params`.
        mass: Take-off mass override, kg (None = the set's mass).
        thrust_preset: Motor command -> force map: ``fw_2025_09``, ``fw_2025_02`` or ``calibrated``.
        thrust_max: ``fw_2025_09``: force of one motor at command 65535, N.
        thrust_full_scale_total: ``fw_2025_02``: total force at command 65536, N.
        hover_command: ``calibrated``: base thrust command that holds this vehicle in hover.
        motor_time_constant: First-order lag of each rotor force, s (0 = off).
        initial_position: Position at power-on, m (world, z >= 0).
        initial_yaw: Heading at power-on, rad (positive = nose left of +x).
        battery_voltage: Battery voltage at power-on, V.
        battery_drain: Voltage drop per second at hover thrust, V/s (scaled by thrust / weight).
        battery_cutoff: The voltage never drops below this, V.
        noise_position: Standard deviation of the logged position, m.
        noise_velocity: Standard deviation of the logged world velocity, m/s.
        noise_attitude: Standard deviation of the logged attitude (per axis, small rotation), rad.
        noise_rate: Standard deviation of the logged body rates, rad/s.
        noise_seed: Seed of the noise generator.
        plant_dt: Plant integration step, s (must divide the 2 ms control period).
        max_body_rate: Numerical guard on each body rate, rad/s.
    """

    params: str = "seed_corrected"
    mass: float | None = None
    thrust_preset: ThrustMapPreset = ThrustMapPreset.FW_2025_09
    thrust_max: float = FW_2025_09_THRUST_MAX
    thrust_full_scale_total: float = FW_2025_02_FULL_SCALE_TOTAL
    hover_command: float = 44200.0  # docs/crazyflie.md: about 44,200 at 33 g
    motor_time_constant: float = 0.07  # model.md: 0.07-0.15 s (rotorpy 0.072 s)
    initial_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw: float = 0.0
    battery_voltage: float = 4.1
    battery_drain: float = 0.0005
    battery_cutoff: float = 3.0
    noise_position: float = 0.0
    noise_velocity: float = 0.0
    noise_attitude: float = 0.0
    noise_rate: float = 0.0
    noise_seed: int = 0
    plant_dt: float = 0.001
    max_body_rate: float = 100.0

    def __post_init__(self) -> None:
        if not isinstance(self.params, (str, Path)) or not str(self.params).strip():
            raise ConfigError(f"vehicle.params = {self.params!r} must be a parameter set name or a TOML path")
        try:
            object.__setattr__(self, "thrust_preset", ThrustMapPreset(self.thrust_preset))
        except ValueError:
            raise ConfigError(
                f"vehicle.thrust_preset = {self.thrust_preset!r} is unknown; "
                f"allowed: {[p.value for p in ThrustMapPreset]}"
            ) from None
        if self.mass is not None:
            _require(self.mass, "mass", "kg", positive=True)
        units = {
            "thrust_max": "N",
            "thrust_full_scale_total": "N",
            "hover_command": "",
            "battery_voltage": "V",
            "plant_dt": "s",
            "max_body_rate": "rad/s",
        }
        for name, unit in units.items():
            _require(getattr(self, name), name, unit, positive=True)
        non_negative = {
            "motor_time_constant": "s",
            "battery_drain": "V/s",
            "battery_cutoff": "V",
            "noise_position": "m",
            "noise_velocity": "m/s",
            "noise_attitude": "rad",
            "noise_rate": "rad/s",
        }
        for name, unit in non_negative.items():
            _require(getattr(self, name), name, unit, positive=False)
        _require(self.initial_yaw, "initial_yaw", "rad", positive=False, allow_negative=True)
        if self.hover_command > 65535:
            raise ConfigError(f"vehicle.hover_command = {self.hover_command!r} must be at most 65535")
        calibrated = self.thrust_preset is ThrustMapPreset.CALIBRATED
        if calibrated and not THRUST_COMMAND_MIN <= self.hover_command <= THRUST_COMMAND_MAX:
            raise ConfigError(
                f"vehicle.hover_command = {self.hover_command!r} must be in [{THRUST_COMMAND_MIN}, "
                f"{THRUST_COMMAND_MAX}] with thrust_preset 'calibrated': the firmware could not hold the vehicle"
            )
        if self.battery_cutoff > self.battery_voltage:
            raise ConfigError(
                f"vehicle.battery_cutoff = {self.battery_cutoff!r} V exceeds "
                f"battery_voltage = {self.battery_voltage!r} V"
            )
        if isinstance(self.noise_seed, bool) or not isinstance(self.noise_seed, int) or self.noise_seed < 0:
            raise ConfigError(f"vehicle.noise_seed = {self.noise_seed!r} must be a non-negative integer")
        pos = self.initial_position
        try:
            pos_t = tuple(float(v) for v in pos)
        except (TypeError, ValueError):
            raise ConfigError(f"vehicle.initial_position = {pos!r} must be three numbers (m)") from None
        if len(pos_t) != 3 or not all(math.isfinite(v) for v in pos_t) or pos_t[2] < 0:
            raise ConfigError(f"vehicle.initial_position = {pos!r} must be three finite numbers (m) with z >= 0")
        object.__setattr__(self, "initial_position", pos_t)
        steps_per_period(CONTROL_DT, self.plant_dt, "the 2 ms firmware control period")

    def load_params(self) -> QuadParams:
        """The parameter set with the mass override applied.

        Raises:
            ConfigError: unknown set or invalid mass.
        """
        params = load_params(self.params)
        if self.mass is not None:
            params = params.with_values(mass=self.mass)
        return params

    def make_thrust_map(self, weight: float) -> ThrustMap:
        """The :class:`~crazympc.setpoint.ThrustMap` of this configuration for a vehicle of ``weight`` N
        (``hover_command`` and ``weight`` only reach a ``calibrated`` map)."""
        calibrated = self.thrust_preset is ThrustMapPreset.CALIBRATED
        return ThrustMap(
            preset=self.thrust_preset,
            thrust_max=self.thrust_max,
            full_scale_total=self.thrust_full_scale_total,
            hover_command=self.hover_command if calibrated else None,
            weight=weight if calibrated else None,
        )

    def with_values(self, **changes: object) -> VehicleConfig:
        """A copy with some fields changed (validated).

        Raises:
            ConfigError: unknown field or invalid value.
        """
        return checked_replace(self, "vehicle field", **changes)


def _require(value: object, name: str, unit: str, positive: bool, allow_negative: bool = False) -> None:
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    if ok and not allow_negative:
        ok = value > 0 if positive else value >= 0
    if not ok:
        if allow_negative:
            what = "a finite number"
        else:
            what = "a positive finite number" if positive else "a finite number >= 0"
        raise ConfigError(f"vehicle.{name} = {value!r}{' ' + unit if unit else ''} must be {what}")


@dataclass(frozen=True)
class StateEstimate:
    """What the firmware's state estimator would report (possibly with noise).

    Attributes:
        time: Firmware time, s.
        position: World position, m.
        velocity: World-frame velocity, m/s.
        quaternion: (qw, qx, qy, qz), body -> world.
        attitude_deg: Right-handed ZYX (roll, pitch, yaw), deg.
        gyro_deg: Body rates, deg/s.
        acc_g: Body-frame specific force (accelerometer), g.
    """

    time: float
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    attitude_deg: tuple[float, float, float]
    gyro_deg: np.ndarray
    acc_g: np.ndarray


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


class Vehicle:
    """The rigid body with a ground, a battery and an optional noisy estimate.

    Args:
        config: Vehicle configuration (default :class:`VehicleConfig`).

    Raises:
        ConfigError: an invalid parameter set or mass.
    """

    def __init__(self, config: VehicleConfig | None = None):
        self.config = config or VehicleConfig()
        self.params = self.config.load_params()
        self.dynamics = Dynamics(self.params, InputModel.MOTOR_THRUST_N)
        self.plant = Plant(self.dynamics, PlantConfig(dt=self.config.plant_dt))
        self.weight = self.params.mass * self.params.gravity
        self.thrust_map = self.config.make_thrust_map(self.weight)
        self.reset()
        # Build the plant's 2 ms period function now, not at the first take-off in real time.
        self.plant.simulate(self._x, self.dynamics.hover_input(), CONTROL_DT)

    def reset(self) -> None:
        """Put the vehicle back at its initial position and heading, at rest, battery full."""
        cfg = self.config
        x = hover_state(cfg.initial_position)
        x[STATE.q] = euler_to_quat(0.0, 0.0, cfg.initial_yaw)
        self._x = x
        self.time = 0.0
        self.battery = float(cfg.battery_voltage)
        self.crashes = 0
        self._thrust = 0.0
        self._resting = x[2] <= 0.0
        self._rng = np.random.default_rng(cfg.noise_seed)

    def make_firmware(self) -> Firmware:
        """A :class:`Firmware` with this vehicle's thrust map and motor lag."""
        return Firmware(self.thrust_map, self.config.motor_time_constant)

    @property
    def state(self) -> np.ndarray:
        """A copy of the true state (13,): p world m, q body->world, v BODY m/s, w body rad/s."""
        return self._x.copy()

    def set_state(self, x: np.ndarray) -> None:
        """Replace the true state (e.g. to hold the vehicle in the air).

        Raises:
            ConfigError: not 13 finite numbers or a zero quaternion.
        """
        arr = np.asarray(x, dtype=float).reshape(-1)
        if arr.shape != (STATE.size,) or not np.all(np.isfinite(arr)) or np.linalg.norm(arr[STATE.q]) == 0:
            raise ConfigError(f"vehicle state must be {STATE.size} finite numbers with a nonzero quaternion")
        arr = arr.copy()
        arr[STATE.q] /= np.linalg.norm(arr[STATE.q])
        self._x = arr
        self._resting = False

    @property
    def on_ground(self) -> bool:
        """True while the vehicle rests on the ground (z = 0, thrust below weight)."""
        return self._resting

    @property
    def total_thrust(self) -> float:
        """Sum of the rotor forces of the last step, N."""
        return self._thrust

    def attitude_deg(self) -> tuple[float, float, float]:
        """True right-handed ZYX (roll, pitch, yaw), deg."""
        r, p, y = quat_to_euler(self._x[STATE.q])
        return math.degrees(r), math.degrees(p), math.degrees(y)

    def gyro_deg(self) -> tuple[float, float, float]:
        """True body rates, deg/s."""
        w = self._x[STATE.w]
        return math.degrees(w[0]), math.degrees(w[1]), math.degrees(w[2])

    def world_velocity(self) -> np.ndarray:
        """True world-frame velocity R(q) v, m/s."""
        return rotation_matrix(self._x[STATE.q]) @ self._x[STATE.v]

    def step(self, motor_forces: np.ndarray, duration: float = CONTROL_DT) -> np.ndarray:
        """Hold the rotor forces (4,) N for ``duration`` s; returns the new true state.

        Raises:
            ConfigError: ``duration`` is not a multiple of ``plant_dt``.
        """
        f = np.asarray(motor_forces, dtype=float)
        if not (np.isfinite(f).all() and (f >= 0.0).all()):
            f = np.clip(np.nan_to_num(f, nan=0.0, posinf=0.0), 0.0, None)
        thrust = float(f.sum())
        self._thrust = thrust
        if self._resting and thrust < self.weight:
            self.time += duration  # still resting: the ground holds it level, nothing moves
            self._drain(thrust, duration)
            return self._x.copy()
        x = self.plant.simulate(self._x, f, duration)
        if not np.all(np.isfinite(x)):
            # Only absurd inputs get here: count a crash and put the vehicle on the ground.
            self.crashes += 1
            xy = self._x[:2] if np.all(np.isfinite(self._x[:2])) else np.asarray(self.config.initial_position[:2])
            x = hover_state((float(xy[0]), float(xy[1]), 0.0))
        lim = self.config.max_body_rate
        x[STATE.w] = np.clip(x[STATE.w], -lim, lim)
        self._x = x
        self._ground(thrust)
        self.time += duration
        self._drain(thrust, duration)
        return self._x.copy()

    def _ground(self, thrust: float) -> None:
        x = self._x
        if x[2] > 0.0:
            self._resting = False
            return
        x[2] = 0.0
        q = x[STATE.q]
        R = rotation_matrix(q)
        v_world = R @ x[STATE.v]
        if v_world[2] < 0.0:
            v_world[2] = 0.0
        if thrust < self.weight:
            _, _, yaw = quat_to_euler(q)
            x[STATE.q] = euler_to_quat(0.0, 0.0, yaw)
            x[STATE.v] = 0.0
            x[STATE.w] = 0.0
            self._resting = True
        else:
            x[STATE.v] = R.T @ v_world
            self._resting = False

    def _drain(self, thrust: float, duration: float) -> None:
        cfg = self.config
        drop = cfg.battery_drain * (thrust / self.weight) * duration
        self.battery = max(cfg.battery_cutoff, self.battery - drop)

    def estimate(self, time: float | None = None) -> StateEstimate:
        """The state estimate the firmware would log, with the configured noise."""
        cfg = self.config
        x = self._x
        q = x[STATE.q].copy()
        R = rotation_matrix(q)
        pos = x[STATE.p].copy()
        vel = R @ x[STATE.v]
        w = x[STATE.w].copy()
        if self._resting:
            acc = R.T @ np.array([0.0, 0.0, 1.0])
        else:
            acc = np.array([0.0, 0.0, self._thrust / self.weight])
        rng = self._rng
        if cfg.noise_position > 0:
            pos = pos + rng.normal(0.0, cfg.noise_position, 3)
        if cfg.noise_velocity > 0:
            vel = vel + rng.normal(0.0, cfg.noise_velocity, 3)
        if cfg.noise_attitude > 0:
            d = rng.normal(0.0, cfg.noise_attitude, 3)
            angle = float(np.linalg.norm(d))
            if angle > 0:
                dq = np.concatenate(([math.cos(angle / 2)], math.sin(angle / 2) * d / angle))
                q = _quat_multiply(q, dq)
                q /= np.linalg.norm(q)
        if cfg.noise_rate > 0:
            w = w + rng.normal(0.0, cfg.noise_rate, 3)
        r, p, y = quat_to_euler(q)
        return StateEstimate(
            time=self.time if time is None else time,
            position=pos,
            velocity=vel,
            quaternion=q,
            attitude_deg=(math.degrees(r), math.degrees(p), math.degrees(y)),
            gyro_deg=np.degrees(w),
            acc_g=acc,
        )


class SimulatedCrazyflie:
    """Firmware and vehicle stepped together in 2 ms control periods, without sockets.

    Args:
        config: Vehicle configuration.
    """

    def __init__(self, config: VehicleConfig | None = None):
        self.vehicle = Vehicle(config)
        self.firmware = self.vehicle.make_firmware()

    @property
    def time(self) -> float:
        """Firmware time since boot, s."""
        return self.firmware.time

    def step(self) -> None:
        """One control period: the firmware reads the true attitude and rates, the vehicle moves."""
        forces = self.firmware.step(self.vehicle.attitude_deg(), self.vehicle.gyro_deg())
        self.vehicle.step(forces, CONTROL_DT)

    def run(self, duration: float, hold: bool = False) -> None:
        """Step for ``duration`` s (rounded to whole control periods).

        Args:
            duration: Simulated time, s.
            hold: Hold the vehicle still where it is (a hand holding it): the firmware runs and the
                motors spin up, but the state is put back after every step.
        """
        held = self.vehicle.state if hold else None
        for _ in range(max(0, round(duration / CONTROL_DT))):
            self.step()
            if held is not None:
                self.vehicle.set_state(held)

    def reboot(self, reset_vehicle: bool = True) -> None:
        """Reboot the firmware; optionally put the vehicle back at its initial state."""
        self.firmware.reboot()
        if reset_vehicle:
            self.vehicle.reset()
