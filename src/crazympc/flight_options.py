"""The flight path's options: plain frozen dataclasses, validated on construction (SI units).

One :class:`SupervisorConfig` holds the safety thresholds; :class:`FlightOptions` and
:class:`CalibrationOptions` each hold one (``supervisor``), nothing is copied. The configuration's
``[flight]`` and ``[flight.supervisor]`` sections are these classes. Pure: no radio, clock or file.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

from crazympc.errors import ConfigError
from crazympc.setpoint import SetpointOptions, ThrustMapPreset


def _number(section: str, name: str, value: object, allowed: str, ok: Callable[[float], bool]) -> None:
    """Raise :class:`ConfigError` naming ``section.name``, the value and what is allowed unless ``ok``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not ok(value):
        raise ConfigError(f"{section}.{name} = {value!r} must be {allowed}")


def _positive(section: str, obj: object, *names: str) -> None:
    for name in names:
        _number(section, name, getattr(obj, name), "a positive finite number", lambda v: v > 0)


def _non_negative(section: str, obj: object, *names: str) -> None:
    for name in names:
        _number(section, name, getattr(obj, name), "a finite number >= 0", lambda v: v >= 0)


def _flag(section: str, obj: object, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not isinstance(v, bool):
            raise ConfigError(f"{section}.{name} = {v!r} must be true or false")


def _numbers(section: str, name: str, value: object, n: int) -> tuple[float, ...]:
    """``value`` as ``n`` finite floats."""
    items = list(value) if isinstance(value, (list, tuple)) else []
    if len(items) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
        raise ConfigError(f"{section}.{name} = {value!r} must be {n} finite numbers")
    out = tuple(float(v) for v in items)
    if not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{section}.{name} = {value!r} must be {n} finite numbers")
    return out


def _optional(section: str, name: str, value: object, allowed: str, ok: Callable[[float], bool]) -> None:
    if value is not None:
        _number(section, name, value, f"{allowed} or None", ok)


def _choice(section: str, name: str, value: object, enum: type[StrEnum]) -> StrEnum:
    try:
        return enum(value)
    except ValueError:
        raise ConfigError(f"{section}.{name} = {value!r} is unknown; allowed: {[e.value for e in enum]}") from None


@dataclass(frozen=True)
class HoverGains:
    """Gains of the hover controller (:class:`crazympc.crazyflie.hover.HoverController`).

    Attributes:
        kp_z, kd_z, ki_z: Height loop, 1/s^2, 1/s, 1/s^3 (natural frequency 2 rad/s, damping 0.75 by
            default).
        kp_xy, kd_xy: Horizontal loop, 1/s^2, 1/s (slow: the firmware's attitude loop lags).
        integral_limit: Bound of ``ki_z * integral``, as a fraction of g.
        max_tilt_deg: Tilt limit, deg.
        max_accel_z: Bound of the height loop's PD acceleration, m/s^2 (the integral comes on top).
    """

    kp_z: float = 4.0
    kd_z: float = 3.0
    ki_z: float = 2.0
    kp_xy: float = 1.5
    kd_xy: float = 1.8
    integral_limit: float = 0.5
    max_tilt_deg: float = 10.0
    max_accel_z: float = 3.0

    def __post_init__(self) -> None:
        names = ("kp_z", "kd_z", "ki_z", "kp_xy", "kd_xy", "integral_limit", "max_tilt_deg", "max_accel_z")
        _non_negative("hover", self, *names)


@dataclass(frozen=True)
class AdaptationOptions:
    """Settings of the online thrust correction (:class:`crazympc.crazyflie.adaptation.ThrustAdaptation`).

    Attributes:
        enabled: Adapt at all (``False``: the correction stays 1).
        window_s: Length of the estimation window, s.
        time_constant_s: Time constant of the correction's approach to the estimate, s.
        lag_s: Velocities are taken this much later than the forces, s.
        bounds: The correction stays in [low, high] (dimensionless).
        min_height: Adapt only while every sample of the window is above this height, m.
        min_force_fraction: Skip windows whose mean commanded force is below this fraction of m g.
    """

    enabled: bool = True
    window_s: float = 0.6
    time_constant_s: float = 0.5
    lag_s: float = 0.08
    bounds: tuple[float, float] = (0.6, 1.6)
    min_height: float = 0.08
    min_force_fraction: float = 0.3

    def __post_init__(self) -> None:
        _positive("adaptation", self, "window_s", "time_constant_s")
        _non_negative("adaptation", self, "lag_s", "min_height", "min_force_fraction")
        _flag("adaptation", self, "enabled")
        lo, hi = _numbers("adaptation", "bounds", self.bounds, 2)
        if not 0 < lo <= 1 <= hi:
            raise ConfigError(f"adaptation.bounds = {self.bounds!r} must satisfy 0 < low <= 1 <= high")
        object.__setattr__(self, "bounds", (lo, hi))


@dataclass(frozen=True)
class SupervisorConfig:
    """The supervisor's safety thresholds (:mod:`crazympc.crazyflie.supervisor`), one set for flights
    and calibrations.

    Attributes:
        geofence_margin: The geofence is the flight volume (a flight's OCP position box, a
            calibration's ``box``) enlarged by this, m.
        takeoff_tol: Deviation from the take-off point that ends the take-off, m.
        hold_time: Time to stay within the task tolerance before landing, s.
        takeoff_timeout: Longest take-off, s.
        task_timeout: Longest tracking + holding after the take-off, s (a path task: the approach to
            its start, and again the track and hold of its end point; the path's own two periods are
            not counted).
        land_timeout: Longest landing, s (then motors off).
        stale_after: A state older than this is stale (LAND blind), s.
        battery_min: LAND below this battery voltage, V ...
        battery_debounce: ... for at least this long, s.
        max_plan_age: Longest use of a previous plan after a failed or late solve, s.
        max_hover_time: Then the hover controller for at most this long, s; then LAND.
        land_cut_height: Below this height a landing ends with the motors off, m.
        blind_land_time: Open-loop descent time without a usable state before the motors are cut, s.
    """

    geofence_margin: float = 0.3
    takeoff_tol: float = 0.1
    hold_time: float = 1.0
    takeoff_timeout: float = 8.0
    task_timeout: float = 15.0
    land_timeout: float = 10.0
    stale_after: float = 0.2
    battery_min: float = 3.1
    battery_debounce: float = 0.3
    max_plan_age: float = 0.5
    max_hover_time: float = 1.0
    land_cut_height: float = 0.05
    blind_land_time: float = 2.0

    def __post_init__(self) -> None:
        section = "supervisor"
        _positive(section, self, "takeoff_tol", "takeoff_timeout", "task_timeout", "land_timeout", "stale_after")
        _positive(section, self, "max_plan_age", "land_cut_height", "blind_land_time")
        _non_negative(section, self, "geofence_margin", "hold_time", "battery_min", "battery_debounce")
        _non_negative(section, self, "max_hover_time")


@dataclass(frozen=True)
class FlightOptions:
    """How a flight is flown (:func:`crazympc.crazyflie.flight.fly`; SI units).

    Attributes:
        rate_hz: Control rate, Hz: one solve and one setpoint per period (independent of the
            controller's h). IPOPT keeps only low rates; the real-time backends are meant for high ones.
        takeoff_height: Height of the take-off point above the start, m (``None``: the task's start
            height if at least 0.1 m, else 0.3 m).
        land_speed: Descent speed of the landing reference, m/s.
        delay_compensation: Predict the measured state forward by the measured latency.
        link_latency: Assumed one-way transport delay of log data, s (added to the prediction).
        deadline_margin: Part of the period reserved for sending and logging, s.
        warmup_solves: Solves on the first state before the thrust is unlocked.
        connect_timeout: Longest connection (TOC and parameter download), s.
        first_state_timeout: Longest wait for the first logged state, s.
        thrust_preset: Thrust map (``None``: ``calibrated`` with a vehicle profile, else ``fw_2025_09``).
        setpoint: Plan -> setpoint options (look-ahead, clips).
        adaptation: Online thrust correction.
        hover_gains: The hover controller used for fallbacks and safe landings.
        fsync_every: Flight-log records between two fsyncs.
        final_zero_time: Zero setpoints keep going out (every 0.1 s) this long after the motors are off,
            s. The firmware counts the vehicle as flying until 2 s after the last motor thrust
            (``supervisor.c`` IS_FLYING_HYSTERESIS_THRESHOLD); a setpoint older than 0.5 s while it
            is "flying" levels it out, older than 2 s locks the supervisor until reboot
            (docs/crazyflie.md). Closing the link sooner than 2 s after motors off leaves a locked vehicle.
        max_duration: Hard limit of the whole flight, s (then motors off).
        gil_switch_interval: ``sys.setswitchinterval`` during the flight, s (restored after; ``None``
            leaves it). CasADi releases the GIL while it solves but takes it back many times per
            solve; with cflib's threads running, each take-back can wait for Python's 5 ms switch
            interval.
        reference_speed: After the take-off the reference moves from the take-off point to the target
            along a straight line at this speed, m/s, node by node over the horizon (``None``: a step).
            A step makes the first solves after it long (warm-started for the old reference), and
            flying on plans that old overshoots.
        thrust_headroom: The OCP's motor-speed bound is lowered so that four motors at the bound give
            the thrust map's largest force (command 60000) divided by this (the firmware's clamp caps
            the collective thrust, a limit the controller must respect when commanding through this
            path); the headroom leaves room for the online correction. ``None`` keeps the bound.
        box_projection: Clip the (predicted) body velocity and rates handed to the NMPC into this
            fraction of the OCP's bounds (``None``: no clipping). The firmware's attitude loop turns
            faster than the OCP's rate bound; from such a state a hard-constrained plan must brake the
            rates within one interval with violent motor-speed differences, and the solver needs many
            iterations near the bound.
        motor_time_constant: First-order lag of each rotor force assumed by the delay compensation, s
            (docs/model.md: 0.07-0.15 s; rotorpy 0.072 s; 0 = none).
        supervisor: The safety thresholds (:class:`SupervisorConfig`).
    """

    rate_hz: float = 50.0
    takeoff_height: float | None = None
    land_speed: float = 0.3
    delay_compensation: bool = True
    link_latency: float = 0.0
    deadline_margin: float = 0.003
    warmup_solves: int = 3
    connect_timeout: float = 10.0
    first_state_timeout: float = 3.0
    thrust_preset: ThrustMapPreset | None = None
    setpoint: SetpointOptions = field(default_factory=SetpointOptions)
    adaptation: AdaptationOptions = field(default_factory=AdaptationOptions)
    hover_gains: HoverGains = field(default_factory=lambda: HoverGains(ki_z=0.5))
    fsync_every: int = 10
    final_zero_time: float = 2.5
    max_duration: float = 120.0
    gil_switch_interval: float | None = 0.0002
    reference_speed: float | None = 0.5
    thrust_headroom: float | None = 1.05
    box_projection: float | None = 0.8
    motor_time_constant: float = 0.07
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)

    def __post_init__(self) -> None:
        s = "flight"
        _number(s, "rate_hz", self.rate_hz, "in 1..500 Hz (the firmware's watchdog wants >= 2 Hz)", _rate_ok)
        _optional(s, "takeoff_height", self.takeoff_height, "a positive height, m", lambda v: v > 0)
        _positive(s, self, "land_speed", "connect_timeout", "first_state_timeout", "max_duration")
        _non_negative(s, self, "link_latency", "deadline_margin", "final_zero_time", "motor_time_constant")
        _flag(s, self, "delay_compensation")
        if self.deadline_margin >= 0.5 / self.rate_hz:
            raise ConfigError(f"flight.deadline_margin = {self.deadline_margin!r} s must be below half the period")
        for name in ("warmup_solves", "fsync_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"flight.{name} = {v!r} must be an integer >= 0")
        _optional(s, "gil_switch_interval", self.gil_switch_interval, "in (0, 0.1] s", lambda v: 0 < v <= 0.1)
        _optional(s, "reference_speed", self.reference_speed, "a positive speed, m/s", lambda v: v > 0)
        _optional(s, "thrust_headroom", self.thrust_headroom, "a number >= 1", lambda v: v >= 1.0)
        _optional(s, "box_projection", self.box_projection, "a fraction in (0, 1]", lambda v: 0 < v <= 1)
        if self.thrust_preset is not None:
            object.__setattr__(self, "thrust_preset", _choice(s, "thrust_preset", self.thrust_preset, ThrustMapPreset))
        for name, kind in (
            ("setpoint", SetpointOptions),
            ("adaptation", AdaptationOptions),
            ("hover_gains", HoverGains),
            ("supervisor", SupervisorConfig),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"flight.{name} = {getattr(self, name)!r} must be a {kind.__name__}")

    @property
    def period(self) -> float:
        """The control period, s."""
        return 1.0 / self.rate_hz


def _rate_ok(r: float) -> bool:
    return 1.0 <= r <= 500.0


@dataclass(frozen=True)
class CalibrationOptions:
    """The calibration flight (:func:`crazympc.crazyflie.calibration.calibrate`; SI units).

    Attributes:
        height: Hover height above the start, m.
        rate_hz: Control rate, Hz.
        climb_speed: Speed of the take-off reference ramp, m/s (gentle).
        land_speed: Descent speed, m/s.
        settle_time: Hover this long before averaging, s.
        average_time: Average the command over this long, s.
        steady_speed: A sample counts if the vertical speed is below this, m/s ...
        steady_tol: ... and the position within this of the hover point, m.
        guess_preset: The thrust map of the first guess (its error is what is measured): a firmware
            preset.
        gains: The height controller (its integral must be able to absorb the guess's error).
        box_min, box_max: The volume the calibration may use, m; the geofence is this box enlarged by
            ``supervisor.geofence_margin`` (as a flight's OCP box).
        connect_timeout: Longest connection, s.
        final_zero_time: Zero setpoints after the motors are off, s (as :class:`FlightOptions`).
        supervisor: The safety thresholds; the calibration sets the take-off tolerance, hold time and
            task timeout from its own settle and average times.
    """

    height: float = 0.3
    rate_hz: float = 50.0
    climb_speed: float = 0.25
    land_speed: float = 0.3
    settle_time: float = 1.5
    average_time: float = 2.0
    steady_speed: float = 0.05
    steady_tol: float = 0.05
    guess_preset: ThrustMapPreset = ThrustMapPreset.FW_2025_09
    gains: HoverGains = field(default_factory=HoverGains)
    box_min: tuple[float, float, float] = (-1.2, -1.2, 0.0)
    box_max: tuple[float, float, float] = (1.2, 1.2, 1.2)
    connect_timeout: float = 10.0
    final_zero_time: float = 2.5
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)

    def __post_init__(self) -> None:
        s = "calibration"
        _positive(s, self, "height", "rate_hz", "climb_speed", "land_speed", "settle_time", "average_time")
        _positive(s, self, "steady_speed", "steady_tol", "connect_timeout")
        _non_negative(s, self, "final_zero_time")
        lo, hi = _numbers(s, "box_min", self.box_min, 3), _numbers(s, "box_max", self.box_max, 3)
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise ConfigError(f"calibration.box_min = {self.box_min!r} must be below box_max = {self.box_max!r}")
        object.__setattr__(self, "box_min", lo)
        object.__setattr__(self, "box_max", hi)
        preset = _choice(s, "guess_preset", self.guess_preset, ThrustMapPreset)
        if preset is ThrustMapPreset.CALIBRATED:
            raise ConfigError(
                "calibration.guess_preset = 'calibrated' must be a firmware preset (fw_2025_09 or fw_2025_02)"
            )
        object.__setattr__(self, "guess_preset", preset)
        if not isinstance(self.supervisor, SupervisorConfig):
            raise ConfigError(f"calibration.supervisor = {self.supervisor!r} must be a SupervisorConfig")
