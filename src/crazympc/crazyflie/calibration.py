"""Vehicle calibration: measure the hover command on the vehicle and keep it in a per-vehicle profile.

:func:`calibrate` takes off gently with the simple height controller (:mod:`crazympc.crazyflie.hover`,
its integral absorbs any thrust-map or mass error), hovers at ``height``, averages the base thrust
command (times cos(tilt)) while the vehicle is steady, lands, and writes a :class:`VehicleProfile`
(TOML) to ``<folder>/<name>.toml`` with ``folder`` by default ``~/.config/crazympc/vehicles``
(``$XDG_CONFIG_HOME/crazympc/vehicles`` when set) and ``name`` derived from the URI unless given.
:func:`crazympc.crazyflie.flight.fly` given the profile selects the ``calibrated`` thrust map
``thrust = hover_command * T_total / (m g)`` (docs/crazyflie.md: "what users expect"), m being the mass of
the controller's model: the model's hover force maps to the vehicle's own hover command whatever the
vehicle really weighs.

The same supervisor guards the calibration flight as a normal one (geofence, stale or NaN state,
battery, link loss, Ctrl-C).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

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
from crazympc.crazyflie.supervisor import Geofence, LandMode, Observation, Phase, Supervisor
from crazympc.dynamics import STATE
from crazympc.errors import ConfigError, CrazyMpcError, LinkError
from crazympc.flight_options import CalibrationOptions, SupervisorConfig
from crazympc.params import load_params
from crazympc.setpoint import (
    THRUST_COMMAND_MAX,
    THRUST_COMMAND_MIN,
    RpytSetpoint,
    SetpointOptions,
    ThrustMap,
    attitude_setpoint,
)

__all__ = [
    "CalibrationError",
    "CalibrationOptions",
    "CalibrationResult",
    "VehicleProfile",
    "calibrate",
    "calibration_supervisor",
    "default_profile_dir",
    "find_profile",
    "profile_name",
]

PROFILE_VERSION = 1


class CalibrationError(CrazyMpcError, RuntimeError):
    """The calibration flight could not measure a hover command."""


# ---- profiles -----------------------------------------------------------------------------------------


def default_profile_dir() -> Path:
    """``$XDG_CONFIG_HOME/crazympc/vehicles`` or ``~/.config/crazympc/vehicles``."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "crazympc" / "vehicles"


def profile_name(uri: str) -> str:
    """A file-name-safe profile name of a URI: ``udp://127.0.0.1:19850`` -> ``udp-127.0.0.1-19850``,
    ``radio://0/80/2M/E7E7E7E7E7`` -> ``radio-0-80-2M-E7E7E7E7E7``."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", uri.strip()).strip("-.")
    if not name:
        raise ConfigError(f"cannot derive a vehicle name from the URI {uri!r}")
    return name


@dataclass(frozen=True)
class VehicleProfile:
    """One vehicle's calibration.

    Attributes:
        name: Profile name (the file stem).
        uri: The URI it was calibrated at.
        hover_command: Base thrust command that holds the vehicle in hover.
        command_std: Standard deviation of the averaged commands.
        samples: Number of commands averaged.
        height: Calibration hover height, m.
        model_set: The parameter set of the model used during calibration (for the record).
        model_mass: Its mass, kg (for the record; the flight uses its own model's mass).
        guess_map: The thrust map the calibration started from.
        calibrated_utc: When.
    """

    name: str
    uri: str
    hover_command: float
    command_std: float = 0.0
    samples: int = 0
    height: float = 0.0
    model_set: str = ""
    model_mass: float = 0.0
    guess_map: str = ""
    calibrated_utc: str = ""

    def __post_init__(self) -> None:
        hc = self.hover_command
        if (
            isinstance(hc, bool)
            or not isinstance(hc, (int, float))
            or not math.isfinite(hc)
            or not (THRUST_COMMAND_MIN <= hc <= THRUST_COMMAND_MAX)
        ):
            raise ConfigError(
                f"vehicle profile {self.name!r}: hover_command = {hc!r} must be in "
                f"[{THRUST_COMMAND_MIN}, {THRUST_COMMAND_MAX}]"
            )

    def to_dict(self) -> dict[str, Any]:
        return {"version": PROFILE_VERSION, **dataclasses.asdict(self)}

    def to_toml(self) -> str:
        lines = ["# crazympc vehicle profile: written by `crazympc calibrate`", ""]
        for key, value in self.to_dict().items():
            if isinstance(value, str):
                lines.append(f"{key} = {json.dumps(value)}")
            elif isinstance(value, bool):
                lines.append(f"{key} = {'true' if value else 'false'}")
            else:
                lines.append(f"{key} = {value!r}")
        return "\n".join(lines) + "\n"

    def save(self, folder: str | Path | None = None) -> Path:
        """Write ``<folder>/<name>.toml`` atomically; returns the path.

        Raises:
            ConfigError: the folder cannot be written.
        """
        d = Path(folder) if folder is not None else default_profile_dir()
        path = d / f"{self.name}.toml"
        tmp = path.with_suffix(".toml.tmp")
        try:
            d.mkdir(parents=True, exist_ok=True)
            tmp.write_text(self.to_toml(), encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            raise ConfigError(f"vehicle profile {str(path)!r} cannot be written: {exc.strerror}") from None
        return path

    @classmethod
    def from_dict(cls, data: dict[str, Any], origin: str = "<dict>") -> VehicleProfile:
        """Validate and build a profile.

        Raises:
            ConfigError: missing or unknown keys, wrong types.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        body = {k: v for k, v in data.items() if k != "version"}
        unknown = sorted(set(body) - known)
        if unknown:
            raise ConfigError(f"{origin}: unknown key(s) {unknown}; allowed: {sorted(known)}")
        for key in ("name", "uri", "hover_command"):
            if key not in body:
                raise ConfigError(f"{origin}: missing key {key!r}")
        try:
            return cls(**body)
        except TypeError as exc:
            raise ConfigError(f"{origin}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> VehicleProfile:
        """Read a profile file.

        Raises:
            ConfigError: unreadable, not TOML, or invalid.
        """
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"vehicle profile {str(p)!r} cannot be read: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"vehicle profile {str(p)!r} is not valid TOML: {exc}") from None
        return cls.from_dict(data, str(p))


def find_profile(
    uri: str | None = None,
    profile: str | Path | None = None,
    folder: str | Path | None = None,
    required: bool = False,
) -> VehicleProfile | None:
    """The vehicle profile to fly with.

    Args:
        uri: The vehicle's URI: its derived name is looked up when ``profile`` is not given.
        profile: A profile file path (``*.toml`` or an existing file) or a profile name in ``folder``.
        folder: The profile folder (default :func:`default_profile_dir`).
        required: Raise instead of returning ``None`` when there is none.

    Raises:
        ConfigError: a named or required profile that does not exist, or an invalid one.
    """
    d = Path(folder) if folder is not None else default_profile_dir()
    if profile is not None:
        p = Path(profile)
        if p.suffix == ".toml" or p.exists():
            if not p.exists():
                raise ConfigError(f"vehicle profile {str(p)!r} does not exist")
            return VehicleProfile.load(p)
        path = d / f"{profile}.toml"
        if not path.exists():
            raise ConfigError(f"no vehicle profile named {str(profile)!r} in {str(d)!r}")
        return VehicleProfile.load(path)
    if uri is None:
        if required:
            raise ConfigError("no vehicle profile given")
        return None
    path = d / f"{profile_name(uri)}.toml"
    if path.exists():
        return VehicleProfile.load(path)
    if required:
        raise ConfigError(f"no vehicle profile for {uri!r} at {str(path)!r}: run `crazympc calibrate {uri}` first")
    return None


# ---- the calibration flight -------------------------------------------------------------------------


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
    flight = _CalibrationFlight(link, opts, params.mass, params.gravity, guess, writer)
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


def calibration_supervisor(opts: CalibrationOptions) -> SupervisorConfig:
    """The supervisor of a calibration flight: ``opts.supervisor`` with the take-off tolerance, hold time
    (settle + average) and task timeout of the calibration (no NMPC plans: no plan fallback)."""
    return dataclasses.replace(
        opts.supervisor,
        takeoff_tol=0.05,
        hold_time=opts.settle_time + opts.average_time,
        task_timeout=opts.supervisor.takeoff_timeout + opts.settle_time + opts.average_time + 5.0,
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
    ):
        self.link, self.opts, self.guess, self.writer = link, opts, guess, writer
        self.mass, self.gravity = mass, gravity
        fence = Geofence.from_box(opts.box_min, opts.box_max, opts.supervisor.geofence_margin)
        self.sup = Supervisor(calibration_supervisor(opts), fence, opts.steady_tol)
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
        sp = attitude_setpoint(cmd.roll, cmd.pitch, 0.0, cmd.total_force, guess, sp_opts)
        if ph is Phase.HOLD and t - sup.phase_since >= opts.settle_time:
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
