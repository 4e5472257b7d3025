"""The firmware's loop rates (``stabilizer_types.h``) and the control period the emulation steps in."""

from __future__ import annotations

#: Attitude and rate PID rate, Hz (docs/crazyflie.md; ``stabilizer_types.h`` ATTITUDE_RATE = RATE_500_HZ).
ATTITUDE_RATE_HZ = 500
#: Control period, s (``controller_pid.c`` ATTITUDE_UPDATE_DT = 1 / ATTITUDE_RATE).
CONTROL_DT = 1.0 / ATTITUDE_RATE_HZ
#: Position-controller rate, Hz (``stabilizer_types.h`` POSITION_RATE = RATE_100_HZ).
POSITION_RATE_HZ = 100
#: Attitude steps per position-controller update (``RATE_DO_EXECUTE(POSITION_RATE, tick)``).
POSITION_EVERY = ATTITUDE_RATE_HZ // POSITION_RATE_HZ
#: Supervisor rate, Hz (``stabilizer_types.h`` RATE_SUPERVISOR = RATE_25_HZ).
SUPERVISOR_RATE_HZ = 25
#: Control steps per supervisor update.
SUPERVISOR_EVERY = ATTITUDE_RATE_HZ // SUPERVISOR_RATE_HZ

#: Cutoff of the firmware's 2-pole gyro low-pass filter, Hz (``sensors_bmi088_bmp3xx.c``
#: GYRO_LPF_CUTOFF_FREQ = 80, ``lpf2p`` at the 1 kHz IMU rate); optional in the emulation.
GYRO_LPF_CUTOFF_HZ = 80.0
