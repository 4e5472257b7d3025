"""Motor commands from the controller's outputs (``power_distribution_quadrotor.c``).

The legacy mixer ``thrust -/+ roll/2 -/+ pitch/2 +/- yaw`` and the cap (all motors lowered by the
excess over 65535, then clamped at idle). The rotor force of a motor command is the thrust map's
(:meth:`crazympc.setpoint.ThrustMap.motor_force`).
"""

from __future__ import annotations

import numpy as np

#: Largest motor command (``power_distribution_quadrotor.c`` powerDistributionCap: UINT16_MAX).
MOTOR_COMMAND_MAX = 65535
#: Idle thrust: 0 on a CF2.1 without arming (``power_distribution_quadrotor.c`` DEFAULT_IDLE_THRUST).
IDLE_THRUST = 0


def mix_legacy(output: tuple[int, int, int], thrust: float) -> np.ndarray:
    """``powerDistributionLegacy`` + ``powerDistributionCap``: motor commands (4,) 0..65535.

    Args:
        output: Rate-loop outputs (roll, pitch, yaw), yaw already negated.
        thrust: Base thrust command.
    """
    roll, pitch, yaw = output
    r = int(roll / 2.0)  # int16_t r = control->roll / 2.0f (truncation)
    p = int(pitch / 2.0)
    raw = np.array(
        [
            int(thrust - r + p + yaw),
            int(thrust - r - p - yaw),
            int(thrust + r - p + yaw),
            int(thrust + r + p - yaw),
        ],
        dtype=np.int64,
    )
    highest = max(0, int(raw.max()))
    reduction = highest - MOTOR_COMMAND_MAX if highest > MOTOR_COMMAND_MAX else 0
    return np.maximum(raw - reduction, IDLE_THRUST)
