"""Vehicle calibration: measure the hover command on the vehicle and keep it in a per-vehicle profile.

:func:`calibrate` takes off gently with the simple height controller (:mod:`crazympc.crazyflie.hover`,
its integral absorbs any thrust-map or mass error), hovers at ``height``, averages the base thrust
command (times cos(tilt)) while the vehicle is steady, optionally flies identification manoeuvres
(:class:`ThrustSteps`, then :class:`AttitudeSteps`), lands, and writes a
:class:`~crazympc.crazyflie.profile.VehicleProfile` (TOML) to ``<folder>/<name>.toml`` with ``folder``
by default ``~/.config/crazympc/vehicles`` (``$XDG_CONFIG_HOME/crazympc/vehicles`` when set) and
``name`` derived from the URI unless given. :func:`crazympc.crazyflie.flight.fly` given the profile
selects the ``calibrated`` thrust map ``thrust = hover_command * T_total / (m g)`` (docs/crazyflie.md:
"what users expect"), m being the mass of the controller's model: the model's hover force maps to the
vehicle's own hover command whatever the vehicle really weighs.

The same supervisor guards the calibration flight as a normal one (geofence, stale or NaN state,
battery, link loss, Ctrl-C), the manoeuvres included.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from crazympc.crazyflie.flightlog import FlightLogWriter
from crazympc.crazyflie.hover import HoverController
from crazympc.crazyflie.link import (
    CflibLink,
    Link,
    StateSample,
    install_sigint_counter,
    restore_sigint,
    rotation,
    send_zero_setpoints,
)
from crazympc.crazyflie.profile import VehicleProfile, default_profile_dir, find_profile, profile_name
from crazympc.crazyflie.supervisor import Geofence, LandMode, Observation, Phase, Supervisor
from crazympc.dynamics import STATE
from crazympc.errors import ConfigError, CrazyMpcError, LinkError
from crazympc.flight_options import CalibrationOptions, SupervisorConfig
from crazympc.params import load_params
from crazympc.setpoint import RpytSetpoint, SetpointOptions, ThrustMap, attitude_setpoint

__all__ = [
    "AttitudeSteps",
    "CalibrationError",
    "CalibrationOptions",
    "CalibrationResult",
    "ThrustSteps",
    "VehicleProfile",
    "calibrate",
    "calibration_supervisor",
    "default_profile_dir",
    "find_profile",
    "profile_name",
]


class CalibrationError(CrazyMpcError, RuntimeError):
    """The calibration flight could not measure a hover command."""


# ---- the calibration flight -------------------------------------------------------------------------


@dataclass(frozen=True)
class ThrustSteps:
    """An identification manoeuvre flown after the hover command is averaged: the height controller's
    force plus a square wave of +-``amplitude`` times the model's weight with ``period`` s, for
    ``duration`` s, so that the log excites the motor lag (:mod:`crazympc.crazyflie.identify`).

    Raises:
        ConfigError: an amplitude outside (0, 0.3] or a non-positive period or duration.
    """

    amplitude: float = 0.1
    period: float = 0.4
    duration: float = 2.0

    def __post_init__(self) -> None:
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in dataclasses.astuple(self))
        if not ok or self.amplitude > 0.3:
            raise ConfigError(f"thrust steps {self!r}: amplitude in (0, 0.3], period and duration > 0 s")

    def force(self, t: float, weight: float) -> float:
        """The step added at ``t`` s into the manoeuvre, N (zero outside it)."""
        if not 0.0 <= t < self.duration:
            return 0.0
        return self.amplitude * weight * (1.0 if (t % self.period) < 0.5 * self.period else -1.0)


@dataclass(frozen=True)
class AttitudeSteps:
    """An identification manoeuvre flown after the hover command is averaged (and after the thrust
    steps, if any): the height controller's roll or pitch plus a doublet pair of steps in each
    ``period`` (+``amplitude_deg`` over its first quarter, -``amplitude_deg`` over the two middle
    ones, + again over the last: the horizontal velocity and position it causes return to zero at the
    end of each period, the largest excursion being about ``g tan(amplitude) (period / 4)^2``, 13 mm
    by default), roll in the even periods and pitch in the odd ones, for ``duration`` s, so that the
    log excites the attitude dynamics and with them the inertia
    (:mod:`crazympc.crazyflie.identify_attitude`). The height controller keeps holding the position
    around them; the supervisor guards them as the rest of the flight.

    Raises:
        ConfigError: an amplitude outside (0, 15] deg or a non-positive period or duration.
    """

    amplitude_deg: float = 5.0
    period: float = 0.5
    duration: float = 2.0

    def __post_init__(self) -> None:
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in dataclasses.astuple(self))
        if not ok or self.amplitude_deg > 15.0:
            raise ConfigError(f"attitude steps {self!r}: amplitude in (0, 15] deg, period and duration > 0 s")

    def angles(self, t: float) -> tuple[float, float]:
        """The (roll, pitch) step added at ``t`` s into the manoeuvre, rad (zero outside it)."""
        if not 0.0 <= t < self.duration:
            return (0.0, 0.0)
        k = math.floor(t / self.period)
        quarter = math.floor(4.0 * (t - k * self.period) / self.period)
        step = math.radians(self.amplitude_deg) * (1.0 if quarter in (0, 3) else -1.0)
        return (step, 0.0) if k % 2 == 0 else (0.0, step)


@dataclass(frozen=True)
class CalibrationResult:
    """The outcome of :func:`calibrate`.

    Attributes:
        profile: The measured profile; ``path``: where it was written (``None`` if not saved).
        guess_command: The hover command the guess map predicted for the model's mass.
        stop_reason: Why the calibration flight ended.
        log_path: The calibration flight's log (``None`` if none was written).
    """

    profile: VehicleProfile
    path: Path | None
    guess_command: float
    stop_reason: str | None
    log_path: Path | None


def calibrate(
    uri: str | None,
    *,
    name: str | None = None,
    profile_dir: str | Path | None = None,
    params_set: str = "seed_corrected",
    options: CalibrationOptions | None = None,
    link: Link | None = None,
    log_path: str | Path | None = None,
    save: bool = True,
    cache_dir: str | Path | None = None,
    steps: ThrustSteps | None = None,
    attitude_steps: AttitudeSteps | None = None,
) -> CalibrationResult:
    """Measure the vehicle's hover command and store it in its profile.

    Args:
        uri: cflib URI (ignored when ``link`` is given).
        name: Profile name (default: derived from the URI).
        profile_dir: Profile folder (default :func:`default_profile_dir`).
        params_set: The model whose mass the guess map and the height controller use.
        options: :class:`~crazympc.flight_options.CalibrationOptions`.
        link: A link to use instead of :class:`~crazympc.crazyflie.link.CflibLink`.
        log_path: Write the calibration flight's log here (JSON lines, as a flight log).
        save: Write the profile.
        cache_dir: cflib's TOC cache folder.
        steps: Fly these thrust steps after averaging (an identification manoeuvre; none by default).
        attitude_steps: Then fly these attitude steps (an identification manoeuvre; none by default).

    Raises:
        LinkError: the connection failed or no state arrived.
        CalibrationError: the flight ended before enough steady samples were averaged.
        ConfigError: invalid options.
    """
    opts = options or CalibrationOptions()
    params = load_params(params_set)
    if link is None:
        if not uri:
            raise ConfigError("calibrate needs a URI or a link")
        link = CflibLink(uri, cache_dir=cache_dir)
    guess = ThrustMap(opts.guess_preset)
    writer = FlightLogWriter(log_path) if log_path is not None else None
    flight = _CalibrationFlight(link, opts, params.mass, params.gravity, guess, writer, steps, attitude_steps)
    flight.params_set = params.name
    previous = install_sigint_counter(flight.on_sigint)
    try:
        link.connect(opts.connect_timeout)
        commands, stop_reason = flight.run()
    finally:
        restore_sigint(previous)
        link.close(5.0)
        if writer is not None:
            writer.close()
    needed = max(5, int(0.5 * opts.average_time * opts.rate_hz))
    if len(commands) < needed:
        raise CalibrationError(
            f"calibration of {link.uri} collected {len(commands)} steady samples, fewer than "
            f"{needed}: {stop_reason or 'the vehicle did not hover steadily'}"
        )
    arr = np.asarray(commands)
    profile = VehicleProfile(
        name=name or profile_name(link.uri),
        uri=link.uri,
        hover_command=round(float(np.mean(arr)), 1),
        command_std=round(float(np.std(arr)), 1),
        samples=len(arr),
        height=opts.height,
        model_set=params.name,
        model_mass=params.mass,
        guess_map=guess.describe(),
        calibrated_utc=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    path = profile.save(profile_dir) if save else None
    guess_command = guess.hover_command_for(params.mass, params.gravity)
    return CalibrationResult(profile, path, guess_command, stop_reason, None if writer is None else writer.path)


def calibration_supervisor(opts: CalibrationOptions, extra_hold: float = 0.0) -> SupervisorConfig:
    """The supervisor of a calibration flight: ``opts.supervisor`` with the take-off tolerance, hold time
    (settle + average + ``extra_hold``, the manoeuvres) and task timeout of the calibration (no NMPC
    plans: no plan fallback)."""
    hold = opts.settle_time + opts.average_time + extra_hold
    return dataclasses.replace(
        opts.supervisor,
        takeoff_tol=0.05,
        hold_time=hold,
        task_timeout=opts.supervisor.takeoff_timeout + hold + 5.0,
        max_plan_age=1.0 / opts.rate_hz,
        max_hover_time=0.0,
    )


class _CalibrationFlight:
    """Take off with the height controller, hover, collect the steady commands, land."""

    def __init__(
        self,
        link: Link,
        opts: CalibrationOptions,
        mass: float,
        gravity: float,
        guess: ThrustMap,
        writer: FlightLogWriter | None,
        steps: ThrustSteps | None = None,
        attitude_steps: AttitudeSteps | None = None,
    ):
        self.link, self.opts, self.guess, self.writer, self.steps = link, opts, guess, writer, steps
        self.attitude_steps = attitude_steps
        self.params_set = "seed_corrected"
        self.mass, self.gravity = mass, gravity
        fence = Geofence.from_box(opts.box_min, opts.box_max, opts.supervisor.geofence_margin)
        self.thrust_steps_time = 0.0 if steps is None else steps.duration
        extra = self.thrust_steps_time + (0.0 if attitude_steps is None else attitude_steps.duration)
        self.manoeuvres = steps is not None or attitude_steps is not None
        self.sup = Supervisor(calibration_supervisor(opts, extra), fence, opts.steady_tol)
        self.hover = HoverController(mass, gravity, opts.gains)
        self.sp_opts = SetpointOptions(max_tilt_deg=opts.gains.max_tilt_deg)
        self.commands: list[float] = []
        self.interrupts = 0
        self.p0 = np.zeros(3)
        self.point = np.zeros(3)
        self.land_from: tuple[float, np.ndarray] | None = None
        self.t_start = self.t_prev = 0.0

    def on_sigint(self, _signum: int, _frame: object) -> None:
        self.interrupts += 1

    def run(self) -> tuple[list[float], str | None]:
        """The whole calibration flight; the steady commands (times cos(tilt)) and why it stopped."""
        link, clock, sup, opts = self.link, self.link.clock, self.sup, self.opts
        self.p0 = self._first_state().x[STATE.p]
        self.point = np.array([self.p0[0], self.p0[1], max(self.p0[2], 0.0) + opts.height])
        self._write_header()
        link.send_setpoint(RpytSetpoint.zero())
        self.t_start = self.t_prev = t_next = clock.now()
        sup.start(self.t_start, f"calibration take-off to {np.round(self.point, 3).tolist()} m")
        period = 1.0 / opts.rate_hz
        k = 0
        while sup.phase is not Phase.STOPPED:
            try:
                self._period(k, clock.now())
                k += 1
                if sup.phase is Phase.STOPPED:
                    break
                t_next += period
                if t_next < clock.now() - period:
                    t_next = clock.now()
                clock.sleep_until(t_next)
            except KeyboardInterrupt:  # raised by a simulated link, or outside the main thread
                self.interrupts += 1
        send_zero_setpoints(link, opts.final_zero_time)
        self._write_summary()
        return self.commands, sup.stop_reason

    def _first_state(self) -> StateSample:
        link, clock = self.link, self.link.clock
        deadline = clock.now() + 3.0
        while True:
            s = link.latest_state()
            if s is not None and np.isfinite(s.x).all():
                return s
            if link.lost is not None or clock.now() > deadline:
                raise LinkError(f"no state from {link.uri} (link: {link.lost or 'up'})")
            clock.sleep_until(clock.now() + 0.01)

    def _period(self, k: int, t: float) -> None:
        """Observe, let the supervisor check, send the height controller's setpoint, log."""
        link, sup = self.link, self.sup
        s = link.latest_state()
        b = link.latest_battery()
        x = None if s is None else s.x
        valid = x is not None and bool(np.isfinite(x).all())
        dev = float(np.linalg.norm(x[STATE.p] - self.point)) if valid else math.inf
        n0 = len(sup.transitions)
        age = None if s is None else max(t - s.t, 0.0)
        sup.check(Observation(t, x, age, None if b is None else b.voltage, link.lost, self.interrupts, dev))
        new = sup.transitions[n0:]
        if any(tr.target is Phase.LAND for tr in new):
            self.land_from = (t, x[STATE.p].copy() if valid else self.point.copy())
        dt = min(t - self.t_prev, 0.1)
        self.t_prev = t
        sp = self._setpoint(t, x if valid else None, dt, dev)
        link.send_setpoint(sp)
        if self.writer is not None:
            record = {
                "type": "cycle",
                "k": k,
                "t": t - self.t_start,
                "phase": sup.phase.value,
                "x_meas": x,
                "state_age": age,
                "deviation": dev,
                "setpoint": sp.to_dict(),
                "target": self.point,
                "source": "hover",
                "thrust_correction": 1.0,
                "samples": len(self.commands),
                "transitions": [tr.to_dict() for tr in new],
            }
            self.writer.write(record, sync=bool(new))

    def _setpoint(self, t: float, x: np.ndarray | None, dt: float, dev: float) -> RpytSetpoint:
        """The phase's setpoint (``x``: the valid measured state); a steady hover's command is kept."""
        sup, opts, point, guess, sp_opts = self.sup, self.opts, self.point, self.guess, self.sp_opts
        ph = sup.phase
        if ph is Phase.STOPPED:
            return RpytSetpoint.zero()
        if ph is Phase.LAND and (sup.land_mode is LandMode.BLIND or x is None):
            return attitude_setpoint(0.0, 0.0, 0.0, 0.9 * self.mass * self.gravity, guess, sp_opts)
        if ph is Phase.LAND:
            assert self.land_from is not None
            z_ref = self.land_from[1][2] - opts.land_speed * (t - self.land_from[0])
            v_ref = np.array([0.0, 0.0, -opts.land_speed if z_ref > 0 else 0.0])
            cmd = self.hover.update(x, np.array([point[0], point[1], max(z_ref, -0.2)]), dt, v_ref=v_ref)
            return attitude_setpoint(cmd.roll, cmd.pitch, 0.0, cmd.total_force, guess, sp_opts)
        z_ref = min(point[2], max(self.p0[2], 0.0) + opts.climb_speed * (t - self.t_start))
        v_ref = np.array([0.0, 0.0, opts.climb_speed if z_ref < point[2] else 0.0])
        cmd = self.hover.update(x, np.array([point[0], point[1], z_ref]), dt, v_ref=v_ref)
        held = t - sup.phase_since if ph is Phase.HOLD else -1.0
        averaged = opts.settle_time + opts.average_time
        step = 0.0 if self.steps is None or held < 0 else self.steps.force(held - averaged, self.mass * self.gravity)
        d_roll = d_pitch = 0.0
        if self.attitude_steps is not None and held >= 0:
            d_roll, d_pitch = self.attitude_steps.angles(held - averaged - self.thrust_steps_time)
        sp = attitude_setpoint(cmd.roll + d_roll, cmd.pitch + d_pitch, 0.0, cmd.total_force + step, guess, sp_opts)
        if opts.settle_time <= held < (averaged if self.manoeuvres else math.inf):
            v_world = rotation(x[STATE.q]) @ x[STATE.v]
            if abs(v_world[2]) < opts.steady_speed and dev < opts.steady_tol and 0 < sp.thrust < 60000:
                self.commands.append(sp.thrust * float(rotation(x[STATE.q])[2, 2]))
        return sp

    def _write_header(self) -> None:
        if self.writer is None:
            return
        fence = self.sup.geofence
        self.writer.write(
            {
                "type": "header",
                "format": 1,
                "kind": "calibration",
                "uri": self.link.uri,
                "method": "hover-pid",
                "task": "calibrate",
                "preset": self.guess.preset.value,
                "rate_hz": self.opts.rate_hz,
                "params_set": self.params_set,
                "model_mass": self.mass,
                "gravity": self.gravity,
                "target": self.point,
                "takeoff_point": self.point,
                "tol": self.opts.steady_tol,
                "geofence_min": fence.lo,
                "geofence_max": fence.hi,
                "options": dataclasses.asdict(self.opts),
            },
            sync=True,
        )

    def _write_summary(self) -> None:
        if self.writer is None:
            return
        arr = np.asarray(self.commands) if self.commands else np.array([np.nan])
        self.writer.write(
            {
                "type": "summary",
                "kind": "calibration",
                "samples": len(self.commands),
                "hover_command": float(np.mean(arr)),
                "command_std": float(np.std(arr)),
                "stop_reason": self.sup.stop_reason,
                "transitions": [tr.to_dict() for tr in self.sup.transitions],
            },
            sync=True,
        )
