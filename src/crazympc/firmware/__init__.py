"""The Crazyflie firmware as far as an rpyt setpoint reaches, emulated in Python (no sockets, no OS).

* :mod:`~crazympc.firmware.crtp`: CRTP packet encoding and decoding (pure functions).
* :mod:`~crazympc.firmware.firmware`: commander, thrust lock, watchdog, supervisor, the attitude
  and rate PID cascade at 500 Hz, the legacy mixer and the thrust mapping.

Used by the onboard command path of the simulated plant (:mod:`crazympc.sim.onboard`), the firmware
PID baseline (:mod:`crazympc.baselines.pid`) and the virtual Crazyflie (:mod:`crazympc.virtual_cf`).
"""
