"""The onboard PID path: setpoints through the emulated Crazyflie firmware into the plant.

With ``plant.command_path = "setpoints"`` the closed loop flies the way the flight path does: each
control period the NMPC plan becomes a roll/pitch/yaw-rate/thrust setpoint
(:func:`crazympc.setpoint.plan_to_setpoint`), cflib packs it as an rpyt packet (pitch
negated, float32: :func:`crazympc.firmware.crtp.encode_rpyt`), and the virtual Crazyflie's
firmware (:class:`crazympc.firmware.firmware.Firmware`: commander, supervisor, attitude and
rate PIDs at 500 Hz, legacy mixer, thrust map) turns it into four rotor forces. This module is the
adapter between that firmware and :class:`crazympc.sim.plant.PlantRun`; it emulates nothing itself.
The caller that chooses the path builds it and hands it to :meth:`crazympc.sim.plant.Plant.start`
(:func:`crazympc.sim.closed_loop.run_closed_loop` does), so the plant knows only the
:class:`~crazympc.sim.plant.Onboard` protocol.

* The firmware's own motor lag is off: the plant's ``motor_tau`` is the one motor model of both paths.
* A rotor force from the firmware's thrust map is the force of the *nominal* rotor; it becomes the
  motor speed ``sqrt(F / Ct_nominal)`` (or the thrust ``F`` for the rotor-thrust input model), so
  that ``plant.thrust_scale`` acts on both paths alike.
* The firmware controls on the true attitude and body rates (as in the virtual Crazyflie); the
  estimate noise of :mod:`crazympc.sim.realism` is what the NMPC sees.
* Before t = 0 the firmware is booted with the vehicle held: one zero-thrust setpoint (the thrust
  lock), ticks until the supervisor allows the motors (auto-arming, about 0.12 s), then the initial
  setpoint and one tick, whose output is the motors' steady state at t = 0.
"""

from __future__ import annotations

import math

import numpy as np

from crazympc.dynamics import STATE, Dynamics, InputModel, quat_to_euler
from crazympc.errors import ConfigError
from crazympc.firmware import crtp
from crazympc.firmware.firmware import Firmware
from crazympc.firmware.rates import CONTROL_DT
from crazympc.setpoint import RpytSetpoint, ThrustMap
from crazympc.sim.timing import steps_per_period

#: Longest boot before the supervisor must allow the motors, s (it needs three 25 Hz updates).
BOOT_TIMEOUT_S = 1.0


def check_plant_step(dt: float) -> int:
    """Plant steps per firmware control period (2 ms, :data:`CONTROL_DT`).

    Raises:
        ConfigError: ``dt`` does not divide 2 ms.
    """
    return steps_per_period(CONTROL_DT, dt, "with plant.command_path = 'setpoints' the firmware's PID period")


def sensors(x: np.ndarray) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """What :meth:`Firmware.step` reads: right-handed ZYX attitude (deg) and body rates (deg/s)."""
    roll, pitch, yaw = quat_to_euler(x[STATE.q])
    w = x[STATE.w]
    return (
        (math.degrees(roll), math.degrees(pitch), math.degrees(yaw)),
        (math.degrees(w[0]), math.degrees(w[1]), math.degrees(w[2])),
    )


class OnboardFirmware:
    """The emulated firmware as the plant's onboard controller (:class:`crazympc.sim.plant.Onboard`).

    Args:
        dynamics: The plant's nominal dynamics (input model and nominal thrust coefficient).
        dt: Plant step, s (must divide 2 ms).
        thrust_map: The firmware's motor command -> rotor force map (default ``fw_2025_09``, the
            map the setpoint conversion assumes by default).

    Attributes:
        firmware: The :class:`Firmware`.
        steps_per_tick: Plant steps per firmware control period.

    Raises:
        ConfigError: ``dt`` does not divide 2 ms.
    """

    def __init__(self, dynamics: Dynamics, dt: float, thrust_map: ThrustMap | None = None):
        self.steps_per_tick = check_plant_step(dt)
        self.dynamics = dynamics
        self.firmware = Firmware(thrust_map or ThrustMap(), motor_time_constant=0.0)

    def boot(self, x: np.ndarray, command: RpytSetpoint) -> np.ndarray:
        """Unlock the thrust, arm, take ``command``, tick once; returns the plant input (4,).

        Raises:
            ConfigError: the supervisor never allows the motors (cannot happen with the emulation's
                auto-arming; guards a changed firmware).
        """
        fw = self.firmware
        self.deliver(RpytSetpoint.zero())
        att, gyro = sensors(x)
        for _ in range(round(BOOT_TIMEOUT_S / CONTROL_DT)):
            if fw.motors_allowed:
                break
            fw.step(att, gyro)
        else:
            raise ConfigError(f"the emulated firmware did not allow the motors within {BOOT_TIMEOUT_S} s of boot")
        self.deliver(command)
        return self.tick(x)

    def deliver(self, command: RpytSetpoint) -> None:
        """An rpyt setpoint arrives, packed as cflib's ``send_setpoint`` packs it (pitch negated)."""
        payload = crtp.encode_rpyt(command.roll_deg, -command.pitch_deg, command.yawrate_deg_s, command.thrust)
        self.firmware.handle_packet(crtp.Port.COMMANDER, 0, payload)

    def tick(self, x: np.ndarray) -> np.ndarray:
        """One 2 ms firmware period at the true state ``x`` (13,); returns the plant input (4,)."""
        forces = self.firmware.step(*sensors(x))
        if self.dynamics.input_model is InputModel.MOTOR_SPEED_KRPM:
            return np.sqrt(np.maximum(forces, 0.0) / self.dynamics.params.thrust_coefficient)
        return np.asarray(forces, dtype=float)
