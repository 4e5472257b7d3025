"""Flying the NMPC on a Crazyflie: setpoint conversion, cflib link, supervisor, flight loop, log, calibration.

* :mod:`~crazympc.setpoint`: plan -> ``send_setpoint`` (the seed's Algorithm 2, corrected),
  thrust maps (pure).
* :mod:`~crazympc.flight_options`: the option dataclasses (flight, supervisor, calibration,
  hover gains, thrust correction); one supervisor configuration for flights and calibrations.
* :mod:`~crazympc.crazyflie.supervisor`: phases, safety rules and input fallbacks (pure).
* :mod:`~crazympc.crazyflie.hover`, :mod:`~crazympc.crazyflie.adaptation`: the simple hover
  controller and the online thrust correction (pure).
* :mod:`~crazympc.crazyflie.link`: cflib 0.1.34 with timeouts; :mod:`~crazympc.crazyflie.simlink`:
  an in-process simulated link and a virtual Crazyflie in a subprocess.
* :mod:`~crazympc.crazyflie.flight` (a package: prediction, planning, worker, course, inputs, loop,
  session): :func:`fly`; :mod:`~crazympc.crazyflie.calibration`:
  :func:`calibrate` and vehicle profiles; :mod:`~crazympc.crazyflie.flightlog`: the log and its report;
  :mod:`~crazympc.crazyflie.commands`: plain functions for the command line.
"""
