"""``crazympc fly | calibrate | virtual-cf | report-flight``: the flight path (plain functions in
:mod:`crazympc.crazyflie.commands`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from crazympc.cli.app import (
    PRESET_HELP,
    ConfigOpt,
    SetOpt,
    _given,
    _shown,
    app,
)
from crazympc.config import TASKS, Method, Preset
from crazympc.crazyflie import commands
from crazympc.setpoint import ThrustMapPreset

_FLY, _CALIBRATE, _VIRTUAL_CF = commands.fly_command, commands.calibrate_command, commands.virtual_cf_command


def _owned(command: Callable[..., Any], param: str, *names: str, help: str) -> Any:
    """An option whose default ``command`` owns: None here, its default named in the help."""
    return typer.Option(*names, help=help + _shown(command, param))


@app.command("fly")
def fly_cmd(
    uri: Annotated[
        str, typer.Option("--uri", help="Crazyflie URI: radio://0/80/2M/E7E7E7E7E7 or udp://127.0.0.1:19850.")
    ],
    method: Annotated[Method | None, _owned(_FLY, "method", "--method", "-m", help="Transcription: dms or dc.")] = None,
    task: Annotated[str | None, _owned(_FLY, "task", "--task", "-t", help=f"Task: {', '.join(TASKS)}.")] = None,
    preset: Annotated[Preset | None, _owned(_FLY, "preset", "--preset", "-p", help=PRESET_HELP)] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    rate_hz: Annotated[float | None, _owned(_FLY, "rate_hz", "--rate", help="Control rate, Hz.")] = None,
    log_dir: Annotated[Path | None, _owned(_FLY, "log_dir", "--log-dir", help="Folder of the flight logs.")] = None,
    vehicle: Annotated[str | None, typer.Option("--vehicle", help="Vehicle profile name or path.")] = None,
    thrust_preset: Annotated[
        ThrustMapPreset | None,
        typer.Option(
            "--thrust-preset", help="Thrust map (default: calibrated with a vehicle profile, else fw_2025_09)."
        ),
    ] = None,
    hold_time: Annotated[
        float | None, _owned(_FLY, "hold_time", "--hold", help="Hold the target this long, s.")
    ] = None,
    timeout: Annotated[float | None, _owned(_FLY, "timeout", "--timeout", help="Connection timeout, s.")] = None,
    report: Annotated[bool, typer.Option("--report", help="Write the flight's figures after landing.")] = False,
) -> None:
    """Fly a real or virtual Crazyflie with the NMPC, behind the safety supervisor.

    The controller is the real-time iteration backend (condensed collocation for dc) unless --config
    or --set choose another (IPOPT cannot keep 50 Hz).
    """
    given = _given(
        method=None if method is None else method.value,
        task=task,
        preset=None if preset is None else preset.value,
        config=config,
        overrides=set_,
        rate_hz=rate_hz,
        log_dir=log_dir,
        vehicle_profile=vehicle,
        thrust_preset=None if thrust_preset is None else thrust_preset.value,
        hold_time=hold_time,
        timeout=timeout,
    )
    raise typer.Exit(_FLY(uri, **given, report=report))


@app.command("calibrate")
def calibrate_cmd(
    uri: Annotated[str, typer.Option("--uri", help="Crazyflie URI.")],
    name: Annotated[str | None, typer.Option("--name", help="Profile name (default: from the URI).")] = None,
    params_set: Annotated[
        str | None, _owned(_CALIBRATE, "params_set", "--params", help="Parameter set of the vehicle model.")
    ] = None,
    height: Annotated[
        float | None, _owned(_CALIBRATE, "height", "--height", help="Hover height above the start, m.")
    ] = None,
    timeout: Annotated[float | None, _owned(_CALIBRATE, "timeout", "--timeout", help="Connection timeout, s.")] = None,
    thrust_steps: Annotated[
        bool, typer.Option("--thrust-steps", help="Then fly small thrust steps, for identify (the motor lag).")
    ] = False,
    attitude_steps: Annotated[
        bool, typer.Option("--attitude-steps", help="Then fly small roll and pitch steps, for identify (inertia).")
    ] = False,
) -> None:
    """Measure the vehicle's hover thrust command and store it in its profile (read by fly)."""
    given = _given(name=name, params_set=params_set, height=height, timeout=timeout)
    raise typer.Exit(_CALIBRATE(uri, **given, thrust_steps=thrust_steps, attitude_steps=attitude_steps))


@app.command("identify")
def identify_cmd(
    logs: Annotated[list[Path], typer.Argument(help="Flight or calibration logs (JSON lines).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Vehicle profile to write (.toml).")] = None,
    name: Annotated[str | None, typer.Option("--name", help="Profile name (a new profile).")] = None,
    base: Annotated[
        str | None, typer.Option("--base", help="Profile (name or path) the identified fields extend.")
    ] = None,
    profile_dir: Annotated[Path | None, typer.Option("--profile-dir", help="Folder of the profiles.")] = None,
    latency: Annotated[
        float | None, typer.Option("--latency", help="Link delay each way, s (default: estimated from the logs).")
    ] = None,
) -> None:
    """Estimate thrust scale, motor lag, drag, latency and inertia scale (with uncertainties) from logs;
    write a vehicle profile."""
    given = _given(out=out, name=name, base_profile=base, profile_dir=profile_dir, latency=latency)
    raise typer.Exit(commands.identify_command(logs, **given))


@app.command("virtual-cf")
def virtual_cf_cmd(
    port: Annotated[int | None, _owned(_VIRTUAL_CF, "port", "--port", help="UDP port.")] = None,
    host: Annotated[
        str | None, _owned(_VIRTUAL_CF, "host", "--host", help="Address to bind (loopback unless told otherwise).")
    ] = None,
    params_set: Annotated[
        str | None, _owned(_VIRTUAL_CF, "params", "--params", help="Parameter set of the vehicle.")
    ] = None,
    mass: Annotated[float | None, typer.Option("--mass", help="Vehicle mass, kg (default: the set's).")] = None,
    thrust_preset: Annotated[
        str | None, _owned(_VIRTUAL_CF, "thrust_preset", "--thrust-preset", help="Firmware thrust map.")
    ] = None,
    thrust_max: Annotated[
        float | None, _owned(_VIRTUAL_CF, "thrust_max", "--thrust-max", help="Per-motor THRUST_MAX, N.")
    ] = None,
    motor_tau: Annotated[
        float | None, _owned(_VIRTUAL_CF, "motor_time_constant", "--motor-tau", help="Motor time constant, s.")
    ] = None,
    noise: Annotated[
        float | None, _owned(_VIRTUAL_CF, "noise_position", "--noise", help="Std of the logged position noise, m.")
    ] = None,
) -> None:
    """Serve a virtual Crazyflie that cflib flies over UDP (udp://HOST:PORT) until Ctrl-C."""
    given = _given(
        port=port,
        host=host,
        params=params_set,
        mass=mass,
        thrust_preset=thrust_preset,
        thrust_max=thrust_max,
        motor_time_constant=motor_tau,
        noise_position=noise,
    )
    raise typer.Exit(_VIRTUAL_CF(**given))


@app.command("report-flight")
def report_flight_cmd(
    log: Annotated[Path, typer.Argument(help="Flight log (JSON lines).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for the figures.")] = None,
) -> None:
    """Turn a flight log into figures."""
    raise typer.Exit(commands.report_flight_command(log, out))
