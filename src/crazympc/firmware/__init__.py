"""The Crazyflie firmware as far as an rpyt setpoint reaches, emulated in Python (no sockets, no OS).

* :mod:`~crazympc.firmware.crtp`: CRTP packet encoding and decoding (pure functions).
* :mod:`~crazympc.firmware.rates`: the loop rates and the 2 ms control period.
* :mod:`~crazympc.firmware.params`: the parameter table (TOC, defaults, C-type storage).
* :mod:`~crazympc.firmware.commander`: setpoint packets -> :class:`~crazympc.firmware.commander.FirmwareSetpoint`
  (thrust lock, threshold, clamp, flight modes).
* :mod:`~crazympc.firmware.supervisor`: arming, is-flying, the commander watchdog, the lock.
* :mod:`~crazympc.firmware.controller_pid`: the attitude and rate PID cascade at 500 Hz.
* :mod:`~crazympc.firmware.power_distribution`: the legacy mixer and cap.
* :mod:`~crazympc.firmware.firmware`: :class:`~crazympc.firmware.firmware.Firmware`, the 2 ms tick
  that runs them in order, then the thrust map (:class:`crazympc.setpoint.ThrustMap`) and motor lag.

Used by the onboard command path of the simulated plant (:mod:`crazympc.sim.onboard`), the firmware
PID baseline (:mod:`crazympc.baselines.pid`) and the virtual Crazyflie (:mod:`crazympc.virtual_cf`).
"""
