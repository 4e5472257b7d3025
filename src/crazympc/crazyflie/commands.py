"""Plain functions behind ``crazympc fly | calibrate | virtual-cf | report-flight`` (no typer here).

Each takes plain arguments, prints a short report to stdout, catches :class:`CrazyMpcError` and prints
one line ``error: ...`` to stderr, and returns the exit code. Wrapping one in a typer command is two
lines::

    @app.command("fly")
    def fly_cmd(uri: str, method: str = "dms", ...):  # the options below, with typer defaults
        raise typer.Exit(fly_command(uri, method, ...))

The defaults live here and in the option dataclasses, nowhere else: a front end passes ``None`` for
an option the user did not give. ``None`` means the command's default (:data:`FLY_PRESET`,
:data:`FLY_METHOD`, ...) or, for an option of :class:`~crazympc.flight_options.FlightOptions`,
:class:`~crazympc.flight_options.CalibrationOptions` or
:class:`~crazympc.virtual_cf.vehicle.VehicleConfig`, that class's default. ``options`` takes the
flight's or calibration's options whole (a configuration's section); the arguments given override
their fields.

Signatures (SI units; ``None``: the default)::

    fly_command(uri, method="dms", task="setpoint", preset="default", config=None, overrides=(),
                rate_hz=None ([flight] rate_hz), log_dir="flights", vehicle_profile=None, profile_dir=None,
                thrust_preset=None, hold_time=None, timeout=None, takeoff_height=None,
                cache_dir=None, report=False, options=None) -> int
        0: reached within the task tolerance, held, landed (a path task: also tracked both periods
        with the tracking RMSE after the first within task.tol); 1: landed (or stopped) safely
        without that; 2: an error (bad option, a task or option the flight cannot fly, no
        connection, link lost in flight). The controller is the
        real-time iteration backend (condensed collocation for dc) unless ``config`` or
        ``overrides`` choose another; with IPOPT use a lower rate_hz (docs/flying.md).
    calibrate_command(uri, name=None, profile_dir=None, params_set=None ("seed_corrected"),
                      height=None, guess_preset=None, timeout=None, log_path=None, cache_dir=None,
                      options=None, thrust_steps=False, attitude_steps=False) -> int
        0: profile written; 2: error (including a calibration that could not hover steadily).
        ``thrust_steps``, ``attitude_steps``: fly the identification manoeuvres (``ThrustSteps()``,
        then ``AttitudeSteps()``) after averaging.
    virtual_cf_command(port=19850, host="127.0.0.1", params=None, mass=None, thrust_preset=None,
                       thrust_max=None, hover_command=None, motor_time_constant=None,
                       noise_position=None, noise_velocity=None, noise_attitude=None, noise_rate=None,
                       noise_seed=None, battery_voltage=None) -> int
        Serves until Ctrl-C; 0 then, 2 on an error (e.g. the port is taken).
    report_flight_command(log, out=None) -> int
        Writes the PNG figures next to the log (``<log stem>_report/``) or into ``out``; 0 or 2.
    identify_command(logs, out=None, name=None, base_profile=None, profile_dir=None, latency=None) -> int
        Fits thrust scale, motor lag, drag, latency (unless ``latency`` gives it) and inertia scale to
        the logs (``crazympc.crazyflie.identify``), prints the estimates (or "not excited"), and with
        ``out`` writes the vehicle profile (``base_profile``, a name in ``profile_dir`` or a path,
        extended with the identified fields); 0 or 2.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.flight_options import CalibrationOptions, FlightOptions

if TYPE_CHECKING:
    from crazympc.crazyflie.flight import FlightResult


def _given(**options: object) -> dict[str, object]:
    """The options that were given (not ``None``): the others keep their dataclass default."""
    return {k: v for k, v in options.items() if v is not None}


def _error(exc: BaseException) -> int:
    msg = " ".join(str(exc).split()) or type(exc).__name__
    print(f"error: {msg}", file=sys.stderr)
    return 2


#: ``fly_command``'s own defaults (the others are those of the option dataclasses).
FLY_METHOD, FLY_TASK, FLY_PRESET, FLY_LOG_DIR = "dms", "setpoint", "default", "flights"


def fly_command(
    uri: str,
    method: str | None = FLY_METHOD,
    task: str | None = FLY_TASK,
    preset: str | None = FLY_PRESET,
    config: str | Path | None = None,
    overrides: Sequence[str] | None = (),
    rate_hz: float | None = None,
    log_dir: str | Path | None = FLY_LOG_DIR,
    vehicle_profile: str | Path | None = None,
    profile_dir: str | Path | None = None,
    thrust_preset: str | None = None,
    hold_time: float | None = None,
    timeout: float | None = None,
    takeoff_height: float | None = None,
    cache_dir: str | Path | None = None,
    report: bool = False,
    options: FlightOptions | None = None,
) -> int:
    """Fly ``task`` with ``method`` on the Crazyflie at ``uri`` and print the outcome.

    The vehicle profile is ``vehicle_profile`` (a name in ``profile_dir`` or a path), else the profile
    derived from the URI if one exists; with a profile the ``calibrated`` thrust map is used unless
    ``thrust_preset`` names a firmware preset.
    ``options`` (e.g. a configuration's ``[flight]`` section) are flown with the arguments given
    overriding their fields; without ``options`` the configuration's ``[flight]`` section is flown.
    ``None`` for any option: its default.
    """
    method, task, preset = method or FLY_METHOD, task or FLY_TASK, preset or FLY_PRESET
    try:
        from crazympc.config import load_config
        from crazympc.crazyflie.calibration import find_profile
        from crazympc.crazyflie.flight import default_log_path, fly
        from crazympc.crazyflie.flightlog import report_flight

        flight_defaults = ["solver.backend=rti"] + (["transcription.condensed=true"] if method == "dc" else [])
        cfg = load_config(method, task, preset, config, [*flight_defaults, *(overrides or ())])
        profile = find_profile(uri, vehicle_profile, profile_dir)
        opts = _flight_options(options or cfg.flight, rate_hz, hold_time, timeout, takeoff_height, thrust_preset)
        log_path = default_log_path(cfg, FLY_LOG_DIR if log_dir is None else log_dir)
        ref = cfg.task.reference()
        aim = f"target {list(cfg.task.target)} m" if ref is None else f"path {cfg.task.path.value} for two periods"
        what = f"{cfg.method.value}/{cfg.task_name} ({cfg.preset})"
        print(f"flying {what} on {uri} at {opts.rate_hz:g} Hz, {aim}; log {log_path}")
        res = fly(uri, cfg, opts, log_path=log_path, profile=profile, cache_dir=cache_dir)
        _print_flight(res)
        if report:
            out = log_path.with_name(log_path.stem + "_report")
            for p in report_flight(log_path, out):
                print(f"  wrote {p}")
        if res.link_lost:
            print(f"error: link lost in flight: {res.stop_reason}", file=sys.stderr)
        return res.exit_code
    except CrazyMpcError as exc:
        return _error(exc)


def _flight_options(
    options: FlightOptions | None,
    rate_hz: float | None,
    hold_time: float | None,
    timeout: float | None,
    takeoff_height: float | None,
    thrust_preset: str | None,
) -> FlightOptions:
    """``options`` (default :class:`FlightOptions`) with the command's arguments that were given."""
    base = options if options is not None else FlightOptions()
    supervisor = dataclasses.replace(base.supervisor, **_given(hold_time=hold_time))
    given = _given(rate_hz=rate_hz, connect_timeout=timeout, takeoff_height=takeoff_height, thrust_preset=thrust_preset)
    return dataclasses.replace(base, supervisor=supervisor, **given)  # type: ignore[arg-type]


def _print_flight(res: FlightResult) -> None:
    for tr in res.transitions:
        print(f"  {tr.source.value:>8} -> {tr.target.value:<8} {tr.reason}")
    med, p95, mx = res.solve_ms
    solve = "no solves" if med is None else f"solve median {med:.1f} ms, p95 {p95:.1f} ms, max {mx:.1f} ms"
    print(
        f"reached: {res.reached} (after {res.time_to_reach or 0:.2f} s), held: {res.held}, landed: "
        f"{res.landed}; {res.cycles} cycles, {solve}, {res.overruns} late, {res.failures} failed; "
        f"thrust map {res.thrust_map}, correction {res.thrust_correction:.3f}"
    )
    if res.path is not None:
        print(_tracking_line(res))


def _tracking_line(res: FlightResult) -> str:
    """A path task's tracking: both periods flown, the RMSE and largest error after the first, the bound."""
    rmse, worst = res.tracking_rmse_m, res.tracking_max_error_m
    window = f"path time {res.tracking_from_s:g}-{res.path_time:g} s"
    if rmse is None or worst is None:
        return f"{res.path}: tracked: {res.tracked}, no samples over {window}"
    return (
        f"{res.path}: tracked: {res.tracked}; tracking RMSE {1e3 * rmse:.1f} mm, max {1e3 * worst:.1f} mm over "
        f"{window} ({res.tracking_samples} cycles); within the {1e3 * (res.tracking_bound_m or 0):.0f} mm bound: "
        f"{res.tracked_within_bound}"
    )


#: The model whose mass the calibration's guess map and height controller use.
CALIBRATE_PARAMS = "seed_corrected"


def calibrate_command(
    uri: str,
    name: str | None = None,
    profile_dir: str | Path | None = None,
    params_set: str | None = None,
    height: float | None = None,
    guess_preset: str | None = None,
    timeout: float | None = None,
    log_path: str | Path | None = None,
    cache_dir: str | Path | None = None,
    options: CalibrationOptions | None = None,
    thrust_steps: bool = False,
    attitude_steps: bool = False,
) -> int:
    """Measure the hover command of the vehicle at ``uri`` and write its profile (``None``: the default;
    ``options`` with the arguments given overriding their fields); ``thrust_steps``: then fly the thrust
    steps of :class:`~crazympc.crazyflie.calibration.ThrustSteps` for ``identify``; ``attitude_steps``:
    then those of :class:`~crazympc.crazyflie.calibration.AttitudeSteps`."""
    params_set = params_set or CALIBRATE_PARAMS
    try:
        from crazympc.crazyflie.calibration import AttitudeSteps, ThrustSteps, calibrate

        given = _given(height=height, guess_preset=guess_preset, connect_timeout=timeout)
        opts = dataclasses.replace(options if options is not None else CalibrationOptions(), **given)
        print(f"calibrating {uri}: hover at {opts.height:g} m above the start")
        res = calibrate(
            uri,
            name=name,
            profile_dir=profile_dir,
            params_set=params_set,
            options=opts,
            log_path=log_path,
            cache_dir=cache_dir,
            steps=ThrustSteps() if thrust_steps else None,
            attitude_steps=AttitudeSteps() if attitude_steps else None,
        )
        p = res.profile
        print(
            f"hover command {p.hover_command:.0f} (std {p.command_std:.0f}, {p.samples} samples); the "
            f"{p.guess_map} map predicted {res.guess_command:.0f} for {p.model_mass:g} kg "
            f"({100 * (p.hover_command / res.guess_command - 1):+.1f} %)"
        )
        print(f"profile {p.name!r} written to {res.path}")
        return 0
    except CrazyMpcError as exc:
        return _error(exc)


def virtual_cf_command(
    port: int = 19850,
    host: str = "127.0.0.1",
    params: str | None = None,
    mass: float | None = None,
    thrust_preset: str | None = None,
    thrust_max: float | None = None,
    hover_command: float | None = None,
    motor_time_constant: float | None = None,
    noise_position: float | None = None,
    noise_velocity: float | None = None,
    noise_attitude: float | None = None,
    noise_rate: float | None = None,
    noise_seed: int | None = None,
    battery_voltage: float | None = None,
) -> int:
    """Serve a virtual Crazyflie on ``udp://host:port`` until Ctrl-C (``None``: ``VehicleConfig``'s default)."""
    try:
        from crazympc.virtual_cf.server import serve
        from crazympc.virtual_cf.vehicle import VehicleConfig

        cfg = VehicleConfig(
            **_given(  # type: ignore[arg-type]
                params=params,
                mass=mass,
                thrust_preset=thrust_preset,
                thrust_max=thrust_max,
                hover_command=hover_command,
                motor_time_constant=motor_time_constant,
                noise_position=noise_position,
                noise_velocity=noise_velocity,
                noise_attitude=noise_attitude,
                noise_rate=noise_rate,
                noise_seed=noise_seed,
                battery_voltage=battery_voltage,
            )
        )
        print(
            f"virtual Crazyflie on udp://{host}:{port} ({cfg.params}, {cfg.thrust_preset}); Ctrl-C stops it",
            flush=True,
        )
        serve(cfg, host=host, port=port)
        return 0
    except CrazyMpcError as exc:
        return _error(exc)


def report_flight_command(log: str | Path, out: str | Path | None = None) -> int:
    """Write the PNG figures of a flight log."""
    try:
        from crazympc.crazyflie.flightlog import report_flight

        log_path = Path(log)
        folder = Path(out) if out is not None else log_path.with_name(log_path.stem + "_report")
        for p in report_flight(log_path, folder):
            print(f"wrote {p}")
        return 0
    except CrazyMpcError as exc:
        return _error(exc)


def identify_command(
    logs: Sequence[str | Path],
    out: str | Path | None = None,
    name: str | None = None,
    base_profile: str | Path | None = None,
    profile_dir: str | Path | None = None,
    latency: float | None = None,
) -> int:
    """Identify the vehicle from flight or calibration logs; print the estimates; write ``out`` (a TOML
    path) when given: ``base_profile`` (e.g. the vehicle's calibration) extended with the identified
    fields, else ``out`` itself if it exists, else a new profile."""
    try:
        from crazympc.crazyflie.calibration import find_profile
        from crazympc.crazyflie.identify import identified_profile, identify

        res = identify(list(logs), latency=latency)
        print(res.report())
        if out is None:
            return 0
        out_path = Path(out)
        if out_path.suffix != ".toml":
            raise ConfigError(f"--out {str(out_path)!r} must be a .toml file")
        if base_profile is not None:
            base = find_profile(profile=base_profile, folder=profile_dir, required=True)
        else:
            base = find_profile(profile=out_path) if out_path.exists() else None
        profile = identified_profile(res, base, name=name or out_path.stem)
        profile = profile.with_values(name=name or out_path.stem)
        path = profile.save(out_path.parent)
        print(f"profile {profile.name!r} written to {path}")
        return 0
    except CrazyMpcError as exc:
        return _error(exc)
