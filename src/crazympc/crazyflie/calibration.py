"""Vehicle calibration: measure the hover command on the vehicle and keep it in a per-vehicle profile.

:func:`calibrate` takes off gently with the simple height controller (:mod:`crazympc.crazyflie.hover`,
its integral absorbs any thrust-map or mass error), hovers at ``height``, averages the base thrust
command (times cos(tilt)) while the vehicle is steady, lands, and writes a :class:`VehicleProfile`
(TOML) to ``<folder>/<name>.toml`` with ``folder`` by default ``~/.config/crazympc/vehicles``
(``$XDG_CONFIG_HOME/crazympc/vehicles`` when set) and ``name`` derived from the URI unless given.
:func:`crazympc.crazyflie.flight.fly` given the profile selects the ``calibrated`` thrust map
``thrust = hover_command * T_total / (m g)`` (crazyflie.md: "what users expect"), m being the mass of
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
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from crazympc.crazyflie.flightlog import FlightLogWriter
from crazympc.crazyflie.hover import HoverController, HoverGains
from crazympc.crazyflie.link import (
    CflibLink,
    Link,
    StateSample,
    install_sigint_counter,
    restore_sigint,
    rotation,
    send_zero_setpoints,
)
from crazympc.crazyflie.supervisor import LandMode, Observation, Phase, Supervisor, SupervisorConfig
from crazympc.dynamics import STATE
from crazympc.errors import ConfigError, CrazyMpcError, LinkError
from crazympc.params import load_params
from crazympc.setpoint import (
    THRUST_COMMAND_MAX,
    THRUST_COMMAND_MIN,
    Setpoint,
    SetpointOptions,
    ThrustMap,
    ThrustMapPreset,
    attitude_setpoint,
)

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
class CalibrationOptions:
    """The calibration flight (SI units).

    Attributes:
        height: Hover height above the start, m.
        rate_hz: Control rate.
        climb_speed: Speed of the take-off reference ramp, m/s (gentle).
        land_speed: Descent speed, m/s.
        settle_time: Hover this long before averaging, s.
        average_time: Average the command over this long, s.
        steady_speed: A sample counts if the vertical speed is below this, m/s ...
        steady_tol: ... and the position within this of the hover point, m.
        guess_preset: The thrust map of the first guess (its error is what is measured).
        gains: The height controller (its integral must be able to absorb the guess's error).
        geofence_min, geofence_max: Geofence, m.
        stale_after, battery_min, connect_timeout, takeoff_timeout, land_timeout, final_zero_time: As for
            a flight (:class:`crazympc.crazyflie.flight.FlightOptions`).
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
    geofence_min: tuple[float, float, float] = (-1.5, -1.5, -0.3)
    geofence_max: tuple[float, float, float] = (1.5, 1.5, 1.5)
    stale_after: float = 0.2
    battery_min: float = 3.1
    connect_timeout: float = 10.0
    takeoff_timeout: float = 8.0
    land_timeout: float = 8.0
    final_zero_time: float = 2.5

    def __post_init__(self) -> None:
        for name in (
            "height",
            "rate_hz",
            "climb_speed",
            "land_speed",
            "settle_time",
            "average_time",
            "steady_speed",
            "steady_tol",
            "connect_timeout",
            "takeoff_timeout",
            "land_timeout",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"calibration.{name} = {v!r} must be a positive number")
        if self.guess_preset == ThrustMapPreset.CALIBRATED:
            raise ConfigError("calibration.guess_preset must be a firmware preset (fw_2025_09 or fw_2025_02)")
        object.__setattr__(self, "guess_preset", ThrustMapPreset(self.guess_preset))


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
        options: :class:`CalibrationOptions`.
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
    the_uri = link.uri
    prof_name = name or profile_name(the_uri)
    guess = ThrustMap(opts.guess_preset)
    writer = FlightLogWriter(log_path) if log_path is not None else None
    interrupts = [0]

    def on_sigint(_signum: int, _frame: object) -> None:
        interrupts[0] += 1

    previous = install_sigint_counter(on_sigint)
    try:
        link.connect(opts.connect_timeout)
        commands, stop_reason = _calibration_flight(link, opts, params.mass, params.gravity, guess, writer, interrupts)
    finally:
        restore_sigint(previous)
        link.close(5.0)
        if writer is not None:
            writer.close()
    needed = max(5, int(0.5 * opts.average_time * opts.rate_hz))
    if len(commands) < needed:
        raise CalibrationError(
            f"calibration of {the_uri} collected {len(commands)} steady samples, fewer than "
            f"{needed}: {stop_reason or 'the vehicle did not hover steadily'}"
        )
    arr = np.asarray(commands)
    profile = VehicleProfile(
        name=prof_name,
        uri=the_uri,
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
    return CalibrationResult(
        profile,
        path,
        guess.hover_command_for(params.mass, params.gravity),
        stop_reason,
        None if writer is None else writer.path,
    )


def _calibration_flight(
    link: Link,
    opts: CalibrationOptions,
    mass: float,
    gravity: float,
    guess: ThrustMap,
    writer: FlightLogWriter | None,
    interrupts: list[int],
) -> tuple[list[float], str | None]:
    clock = link.clock
    period = 1.0 / opts.rate_hz
    deadline = clock.now() + 3.0
    first: StateSample | None = None
    while first is None:
        s = link.latest_state()
        if s is not None and np.isfinite(s.x).all():
            first = s
        elif link.lost is not None or clock.now() > deadline:
            raise LinkError(f"no state from {link.uri} (link: {link.lost or 'up'})")
        else:
            clock.sleep_until(clock.now() + 0.01)
    p0 = first.x[STATE.p]
    point = np.array([p0[0], p0[1], max(p0[2], 0.0) + opts.height])
    sup = Supervisor(
        SupervisorConfig(
            geofence_min=opts.geofence_min,
            geofence_max=opts.geofence_max,
            tol=opts.steady_tol,
            takeoff_tol=0.05,
            hold_time=opts.settle_time + opts.average_time,
            takeoff_timeout=opts.takeoff_timeout,
            task_timeout=opts.takeoff_timeout + opts.settle_time + opts.average_time + 5.0,
            land_timeout=opts.land_timeout,
            stale_after=opts.stale_after,
            battery_min=opts.battery_min,
            max_plan_age=period,
            max_hover_time=0.0,
        )
    )
    hover = HoverController(mass, gravity, opts.gains)
    sp_opts = SetpointOptions(max_tilt_deg=opts.gains.max_tilt_deg)
    commands: list[float] = []
    if writer is not None:
        writer.write(
            {
                "type": "header",
                "format": 1,
                "kind": "calibration",
                "uri": link.uri,
                "method": "hover-pid",
                "task": "calibrate",
                "preset": guess.preset.value,
                "rate_hz": opts.rate_hz,
                "target": point,
                "takeoff_point": point,
                "tol": opts.steady_tol,
                "geofence_min": opts.geofence_min,
                "geofence_max": opts.geofence_max,
                "options": dataclasses.asdict(opts),
            },
            sync=True,
        )
    link.send_setpoint(Setpoint.zero())
    t_start = clock.now()
    sup.start(t_start, f"calibration take-off to {np.round(point, 3).tolist()} m")
    land_from: tuple[float, np.ndarray] | None = None
    t_prev = t_start
    t_next = t_start
    k = 0
    while sup.phase is not Phase.STOPPED:
        try:
            t = clock.now()
            s = link.latest_state()
            b = link.latest_battery()
            x = None if s is None else s.x
            valid = x is not None and bool(np.isfinite(x).all())
            dev = float(np.linalg.norm(x[STATE.p] - point)) if valid else math.inf
            n0 = len(sup.transitions)
            sup.check(
                Observation(
                    t,
                    x,
                    None if s is None else max(t - s.t, 0.0),
                    None if b is None else b.voltage,
                    link.lost,
                    interrupts[0],
                    dev,
                )
            )
            new = sup.transitions[n0:]
            if any(tr.target is Phase.LAND for tr in new):
                land_from = (t, x[STATE.p].copy() if valid else point.copy())
            dt = min(t - t_prev, 0.1)
            t_prev = t
            ph = sup.phase
            if ph is Phase.STOPPED:
                sp = Setpoint.zero()
            elif ph is Phase.LAND and (sup.land_mode is LandMode.BLIND or not valid):
                sp = attitude_setpoint(0.0, 0.0, 0.0, 0.9 * mass * gravity, guess, sp_opts)
            elif ph is Phase.LAND:
                assert land_from is not None
                z_ref = land_from[1][2] - opts.land_speed * (t - land_from[0])
                v_ref = np.array([0.0, 0.0, -opts.land_speed if z_ref > 0 else 0.0])
                cmd = hover.update(x, np.array([point[0], point[1], max(z_ref, -0.2)]), dt, v_ref=v_ref)
                sp = attitude_setpoint(cmd.roll, cmd.pitch, 0.0, cmd.total_force, guess, sp_opts)
            else:
                z_ref = min(point[2], max(p0[2], 0.0) + opts.climb_speed * (t - t_start))
                v_ref = np.array([0.0, 0.0, opts.climb_speed if z_ref < point[2] else 0.0])
                cmd = hover.update(x, np.array([point[0], point[1], z_ref]), dt, v_ref=v_ref)
                sp = attitude_setpoint(cmd.roll, cmd.pitch, 0.0, cmd.total_force, guess, sp_opts)
                if ph is Phase.HOLD and t - sup.phase_since >= opts.settle_time:
                    v_world = rotation(x[STATE.q]) @ x[STATE.v]
                    if abs(v_world[2]) < opts.steady_speed and dev < opts.steady_tol and 0 < sp.thrust < 60000:
                        commands.append(sp.thrust * float(rotation(x[STATE.q])[2, 2]))
            link.send_setpoint(sp)
            if writer is not None:
                writer.write(
                    {
                        "type": "cycle",
                        "k": k,
                        "t": t - t_start,
                        "phase": sup.phase.value,
                        "x_meas": x,
                        "deviation": dev,
                        "setpoint": sp.to_dict(),
                        "target": point,
                        "source": "hover",
                        "thrust_correction": 1.0,
                        "samples": len(commands),
                        "transitions": [tr.to_dict() for tr in new],
                    },
                    sync=bool(new),
                )
            k += 1
            if sup.phase is Phase.STOPPED:
                break
            t_next += period
            if t_next < clock.now() - period:
                t_next = clock.now()
            clock.sleep_until(t_next)
        except KeyboardInterrupt:  # raised by a simulated link, or outside the main thread
            interrupts[0] += 1
    send_zero_setpoints(link, opts.final_zero_time)
    if writer is not None:
        arr = np.asarray(commands) if commands else np.array([np.nan])
        writer.write(
            {
                "type": "summary",
                "kind": "calibration",
                "samples": len(commands),
                "hover_command": float(np.mean(arr)),
                "command_std": float(np.std(arr)),
                "stop_reason": sup.stop_reason,
                "transitions": [tr.to_dict() for tr in sup.transitions],
            },
            sync=True,
        )
    return commands, sup.stop_reason
