"""The supervisor (``supervisor.c`` / ``supervisor_state_machine.c``), run at 25 Hz.

Auto-arming, is-flying detection (any motor above idle, 2 s hysteresis) and the commander
watchdog: a setpoint older than 500 ms while flying levels out (roll = pitch = 0, yaw rate 0,
thrust kept); older than 2 s while flying goes to free fall and then *Locked* (motors off until
reboot). ``stabilizer.stop`` does the same. Not emulated: tumble detection and arming requests
(a CF2.1 auto-arms).
"""

from __future__ import annotations

from enum import IntEnum

from crazympc.firmware.commander import AxisMode, FirmwareSetpoint

#: Setpoint age that levels the vehicle out while flying, s (``supervisor.c`` COMMANDER_WDT_TIMEOUT_STABILIZE).
WDT_LEVEL_OUT_S = 0.5
#: Setpoint age that cuts the motors and locks while flying, s (``supervisor.c`` COMMANDER_WDT_TIMEOUT_SHUTDOWN).
WDT_SHUTDOWN_S = 2.0
#: Low thrust must last this long before the supervisor says "not flying", s
#: (``supervisor.c`` IS_FLYING_HYSTERESIS_THRESHOLD).
IS_FLYING_HYSTERESIS_S = 2.0


class SupervisorState(IntEnum):
    """Supervisor states (``supervisor_state_machine.h``)."""

    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    READY_TO_FLY = 3
    FLYING = 4
    LANDED = 5
    RESET = 6
    WARNING_LEVEL_OUT = 7
    EXCEPT_FREE_FALL = 8
    LOCKED = 9


#: The states in which ``supervisorAreMotorsAllowedToRun`` is true.
MOTORS_ALLOWED = frozenset(
    {SupervisorState.READY_TO_FLY, SupervisorState.FLYING, SupervisorState.WARNING_LEVEL_OUT, SupervisorState.LANDED}
)


def next_state(
    s: SupervisorState, *, estop: bool, armed: bool, is_flying: bool, wdt_warning: bool, wdt_timeout: bool
) -> SupervisorState:
    """``supervisorStateUpdate``: the state after one update from ``s`` (no tumble check)."""
    S = SupervisorState
    if s is S.NOT_INITIALIZED:
        return S.PRE_FLIGHT_CHECKS_NOT_PASSED
    if s is S.PRE_FLIGHT_CHECKS_NOT_PASSED:
        return S.EXCEPT_FREE_FALL if estop else S.PRE_FLIGHT_CHECKS_PASSED
    if s is S.PRE_FLIGHT_CHECKS_PASSED:
        if estop:
            return S.EXCEPT_FREE_FALL
        return S.READY_TO_FLY if armed else s
    if s is S.READY_TO_FLY:
        if estop:
            return S.EXCEPT_FREE_FALL
        if not armed:
            return S.PRE_FLIGHT_CHECKS_NOT_PASSED
        return S.FLYING if is_flying else s
    if s is S.FLYING:
        if wdt_timeout or estop or not armed:
            return S.EXCEPT_FREE_FALL
        if wdt_warning:
            return S.WARNING_LEVEL_OUT
        return s if is_flying else S.LANDED
    if s is S.WARNING_LEVEL_OUT:
        if wdt_timeout or estop or not armed:
            return S.EXCEPT_FREE_FALL
        return s if wdt_warning else S.FLYING
    return {S.LANDED: S.RESET, S.RESET: S.PRE_FLIGHT_CHECKS_NOT_PASSED, S.EXCEPT_FREE_FALL: S.LOCKED}.get(s, s)


def override_setpoint(sp: FirmwareSetpoint, s: SupervisorState) -> FirmwareSetpoint:
    """``supervisorOverrideSetpoint``: level out (thrust kept) or the null setpoint (motors stop)."""
    S = SupervisorState
    if s in (S.READY_TO_FLY, S.LANDED, S.FLYING):
        return sp
    if s is S.WARNING_LEVEL_OUT:
        sp.mode_x = sp.mode_y = AxisMode.DISABLE  # z kept as it is
        sp.mode_roll, sp.mode_pitch, sp.mode_yaw = AxisMode.ABS, AxisMode.ABS, AxisMode.VELOCITY
        sp.roll = sp.pitch = 0.0
        sp.yaw_rate = 0.0
        return sp  # thrust kept
    return FirmwareSetpoint(timestamp=sp.timestamp)  # null setpoint: motors stop


def supervisor_info(s: SupervisorState, armed: bool) -> int:
    """The ``supervisor.info`` bitfield (``supervisor.c`` updateLogData)."""
    bits = 0
    if s is SupervisorState.PRE_FLIGHT_CHECKS_PASSED:
        bits |= 0x0001  # can be armed
    if armed:
        bits |= 0x0002  # is armed
    bits |= 0x0004  # auto arm (CF2.1 default, no CONFIG_MOTORS_REQUIRE_ARMING)
    if s in MOTORS_ALLOWED:
        bits |= 0x0008  # can fly
    if s in (SupervisorState.FLYING, SupervisorState.WARNING_LEVEL_OUT):
        bits |= 0x0010
    if s is SupervisorState.LOCKED:
        bits |= 0x0040
    return bits
