"""A link to the project's plant with its realism options, for flights and calibrations in simulated time.

:class:`PlantCrazyflie` is the simulated vehicle of ``crazympc simulate`` with
``plant.command_path = "setpoints"`` (:class:`crazympc.sim.plant.Plant` with a
:class:`~crazympc.sim.realism.PlantRealism`: a scaled mass, inertia and thrust coefficient, motor lag
on the motor speeds, linear drag, wind and gusts, estimate noise and bias; the emulated firmware as its
onboard controller, :class:`crazympc.sim.onboard.OnboardFirmware`) plus what a vehicle on a desk needs
and that plant has not: a ground at z = 0 (the vehicle rests there level while its rotors give less
than its weight, as :class:`crazympc.virtual_cf.vehicle.Vehicle` does) and a constant battery voltage.
:class:`PlantLink` is a :class:`~crazympc.crazyflie.simlink.SimulatedLink` (simulated clock, the rpyt
wire format, the ``stateEstimateZ`` encoding, the link's latency and faults) that flies it, so that
``fly`` and ``calibrate`` write logs of a vehicle whose parameters are known exactly: the logs
``identify`` is tested on.

The plant's ``latency`` must be 0: the link's ``latency`` delays setpoints and samples instead.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from crazympc.crazyflie.simlink import LinkFaults, SimulatedLink
from crazympc.dynamics import STATE, Dynamics, InputModel, euler_to_quat, hover_state, quat_to_euler, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.firmware.rates import CONTROL_DT
from crazympc.params import load_params
from crazympc.setpoint import RpytSetpoint, ThrustMap
from crazympc.sim.onboard import OnboardFirmware
from crazympc.sim.plant import Plant, PlantConfig, PlantRun
from crazympc.sim.realism import CommandPath, PlantRealism, estimate_state
from crazympc.virtual_cf.vehicle import StateEstimate

__all__ = ["PlantCrazyflie", "PlantLink"]


class _GroundedRun(PlantRun):
    """A plant run whose rigid-body state the ground may set (the motor states are kept)."""

    def place(self, x: np.ndarray) -> None:
        self._xe[: STATE.size] = x


class PlantCrazyflie:
    """The plant with realism options behind the emulated firmware, on a ground, in 2 ms steps.

    Args:
        realism: The plant's realism options (``command_path`` is set to ``setpoints``; it needs a
            ``motor_tau`` > 0 and ``latency`` = 0).
        params_set: The nominal vehicle (the realism's scales apply to it).
        thrust_map: The firmware's motor command -> force map of the nominal rotor.
        dt: The plant step, s.
        battery_voltage: The constant battery voltage logged, V.

    Raises:
        ConfigError: invalid realism options, a plant latency, or an unknown parameter set.
    """

    def __init__(
        self,
        realism: PlantRealism,
        params_set: str = "seed_corrected",
        thrust_map: ThrustMap | None = None,
        dt: float = 0.001,
        battery_voltage: float = 4.1,
    ):
        if realism.latency != 0.0:
            raise ConfigError(f"plant.latency = {realism.latency!r} s: a plant link delays by its own latency")
        realism = dataclasses.replace(realism, command_path=CommandPath.SETPOINTS)
        nominal = Dynamics(load_params(params_set), InputModel.MOTOR_SPEED_KRPM)
        self.plant = Plant(nominal, PlantConfig(dt=dt), realism)
        self.realism = realism
        self.onboard = OnboardFirmware(nominal, dt, thrust_map)
        self.firmware = self.onboard.firmware
        self.vehicle = self  # what SimulatedLink reads: estimate() and battery
        self.battery = float(battery_voltage)
        params = self.plant.dynamics.params
        self.weight = params.mass * params.gravity
        self._ct = params.thrust_coefficient
        self._rng = np.random.default_rng(realism.seed)
        self._x_rest = hover_state((0.0, 0.0, 0.0))
        self._run = _GroundedRun(self.plant, self._x_rest, self._rng, RpytSetpoint.zero(), self.onboard)
        self.resting = True

    @property
    def time(self) -> float:
        """Firmware time, s."""
        return self.firmware.time

    @property
    def state(self) -> np.ndarray:
        """The true state (13,)."""
        return self._run.x

    def rotor_thrust(self) -> float:
        """The rotors' total force now, N (from the lagging motor speeds)."""
        speeds = self._run.motor_speeds
        return float(self._ct * np.sum(np.asarray(speeds) ** 2))

    def step(self) -> None:
        """One 2 ms firmware period: the firmware ticks, the plant moves, the ground holds it."""
        self._run.advance(self.onboard.steps_per_tick)
        x = self._run.x
        if x[2] > 0.0:
            self.resting = False
            return
        thrust = self.rotor_thrust()
        x[2] = 0.0
        R = rotation_matrix(x[STATE.q])
        v_world = R @ x[STATE.v]
        if thrust < self.weight:
            x[STATE.q] = euler_to_quat(0.0, 0.0, quat_to_euler(x[STATE.q])[2])
            x[STATE.v] = 0.0
            x[STATE.w] = 0.0
            self.resting = True
        else:
            v_world[2] = max(v_world[2], 0.0)
            x[STATE.v] = R.T @ v_world
        self._run.place(x)

    def run(self, duration: float) -> None:
        """Step for ``duration`` s (whole 2 ms periods)."""
        for _ in range(max(0, round(duration / CONTROL_DT))):
            self.step()

    def estimate(self, time: float | None = None) -> StateEstimate:
        """The estimate logged: the true state with the realism's noise and bias."""
        x = estimate_state(self._run.x, self.realism, self._rng)
        q = x[STATE.q] / np.linalg.norm(x[STATE.q])
        r, p, y = quat_to_euler(q)
        return StateEstimate(
            time=self.time if time is None else time,
            position=x[STATE.p].copy(),
            velocity=rotation_matrix(q) @ x[STATE.v],
            quaternion=q,
            attitude_deg=(math.degrees(r), math.degrees(p), math.degrees(y)),
            gyro_deg=np.degrees(x[STATE.w]),
            acc_g=np.array([0.0, 0.0, 1.0]),
        )


class PlantLink(SimulatedLink):
    """A :class:`~crazympc.crazyflie.simlink.SimulatedLink` that flies a :class:`PlantCrazyflie`.

    Args:
        vehicle: The plant vehicle.
        faults, log_period, battery_period, latency, uri: As :class:`SimulatedLink`'s.
    """

    def __init__(
        self,
        vehicle: PlantCrazyflie,
        faults: LinkFaults | None = None,
        log_period: float = 0.01,
        battery_period: float = 0.1,
        latency: float = 0.0,
        uri: str = "sim://plant",
    ):
        super().__init__(None, faults, log_period, battery_period, latency, uri)
        self.sim = vehicle  # type: ignore[assignment]
