"""A virtual Crazyflie 2.1 that the real, unmodified cflib client connects to over UDP on loopback.

* :mod:`~crazympc.firmware.crtp`: CRTP packet encoding/decoding (pure functions).
* :mod:`~crazympc.firmware.firmware`: the firmware emulation (thrust lock, watchdog,
  supervisor, PID cascade, legacy mixer, thrust mapping, motor lag), one module per stage.
* :mod:`~crazympc.virtual_cf.vehicle`: the physics (the project's dynamics and plant plus a
  ground, a battery and optional estimate noise) and :class:`SimulatedCrazyflie` (no sockets).
* :mod:`~crazympc.virtual_cf.services`: the CRTP services (link, platform, log, param, commander).
* :mod:`~crazympc.virtual_cf.peer`: one link, one pilot: which peer the server serves.
* :mod:`~crazympc.virtual_cf.server`: the UDP server cflib connects to.
"""

from crazympc.firmware.crtp import CrtpError, CrtpPacket, Port
from crazympc.firmware.firmware import Firmware
from crazympc.firmware.supervisor import SupervisorState
from crazympc.setpoint import ThrustMap, ThrustMapPreset
from crazympc.virtual_cf.server import DEFAULT_PORT, LINK_TIMEOUT, ServerStats, Snapshot, VirtualCrazyflie, serve
from crazympc.virtual_cf.vehicle import SimulatedCrazyflie, StateEstimate, Vehicle, VehicleConfig

__all__ = [
    "DEFAULT_PORT",
    "LINK_TIMEOUT",
    "CrtpError",
    "CrtpPacket",
    "Firmware",
    "Port",
    "ServerStats",
    "SimulatedCrazyflie",
    "Snapshot",
    "StateEstimate",
    "SupervisorState",
    "ThrustMap",
    "ThrustMapPreset",
    "Vehicle",
    "VehicleConfig",
    "VirtualCrazyflie",
    "serve",
]
