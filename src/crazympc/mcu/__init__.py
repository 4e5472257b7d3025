"""The project's real-time iteration on the Crazyflie's microcontroller (``crazympc mcu``).

The RTI step of the project's OCP generated as self-contained C (CasADi's stage functions, the
project's glue in ``mcu/c/`` and DAQP, a dual active-set QP solver whose C sources come from its
PyPI sdist), cross-compiled for the STM32F405 (Cortex-M4F), run under QEMU on a recorded closed-loop
sequence and compared with the host ([docs/mcu.md](../../../docs/mcu.md)):

* :mod:`~crazympc.mcu.options`: what is built (N, h, precision, preset);
* :mod:`~crazympc.mcu.sequence`: the recorded closed loop and the Python step on it;
* :mod:`~crazympc.mcu.generate`: the C sources; :mod:`~crazympc.mcu.daqp_source`: DAQP's;
* :mod:`~crazympc.mcu.build`, :mod:`~crazympc.mcu.run`: compile, run, compare; ``mcu.json``
  (:mod:`~crazympc.mcu.report`).
"""
