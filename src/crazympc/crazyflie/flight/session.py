"""One flight session: build the controller from the configuration, connect, fly, close, keep the log."""

from __future__ import annotations

import sys
from datetime import UTC, datetime
from pathlib import Path

from crazympc.config import RunConfig
from crazympc.controller import Controller
from crazympc.crazyflie.calibration import VehicleProfile
from crazympc.crazyflie.flight.loop import FlightLoop
from crazympc.crazyflie.flight.result import FlightResult
from crazympc.crazyflie.flight.thrust import flight_config, resolve_thrust_map
from crazympc.crazyflie.flightlog import FlightLogWriter
from crazympc.crazyflie.link import CflibLink, Link, install_sigint_counter, restore_sigint
from crazympc.errors import ConfigError, CrazyMpcError, LinkError
from crazympc.flight_options import FlightOptions
from crazympc.runner import build_controller, build_dynamics, build_ocp, build_transcription


def default_log_path(cfg: RunConfig, folder: str | Path = "flights") -> Path:
    """``<folder>/<UTC time>_<method>_<task>.jsonl``."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(folder) / f"{stamp}_{cfg.method.value}_{cfg.task_name}.jsonl"


def fly(
    uri: str | None,
    cfg: RunConfig,
    options: FlightOptions | None = None,
    *,
    log_path: str | Path | None = None,
    profile: VehicleProfile | None = None,
    controller: Controller | None = None,
    link: Link | None = None,
    cache_dir: str | Path | None = None,
) -> FlightResult:
    """Fly the configured task on the Crazyflie at ``uri`` (or over ``link``).

    Args:
        uri: cflib URI (ignored when ``link`` is given).
        cfg: The run configuration (method, preset, task, OCP, solver): the controller is built from
            it unless ``controller`` is given; the task's target, tolerance and start height are used.
        options: :class:`~crazympc.flight_options.FlightOptions`.
        log_path: The flight log (default :func:`default_log_path`).
        profile: The vehicle's calibration (selects the ``calibrated`` thrust map).
        controller: A controller to use instead of building one (:class:`crazympc.controller.Controller`
            whose ``nlp.N`` is its number of intervals).
        link: A link to use instead of :class:`~crazympc.crazyflie.link.CflibLink` (e.g. a
            :class:`~crazympc.crazyflie.simlink.SimulatedLink`).
        cache_dir: cflib's TOC cache folder.

    Returns:
        The :class:`FlightResult` (also the log's summary). Safety events end in a landing and a
        result, not an exception.

    Raises:
        LinkError: the connection failed or no state arrived (nothing was flown).
        ConfigError: invalid options, a thrust map without its profile, or a vehicle outside the geofence.
    """
    opts = options or FlightOptions()
    dynamics = build_dynamics(cfg)
    thrust_map = resolve_thrust_map(dynamics, opts.thrust_preset, profile)
    if opts.thrust_headroom is not None:
        cfg = flight_config(cfg, dynamics, thrust_map, opts.thrust_headroom)
    ocp = build_ocp(cfg, dynamics)
    if controller is None:
        controller = build_controller(cfg, build_transcription(cfg).transcribe(ocp))
    if link is None:
        if not uri:
            raise ConfigError("fly needs a URI or a link")
        link = CflibLink(uri, cache_dir=cache_dir)
    path = Path(log_path) if log_path is not None else default_log_path(cfg)
    writer = FlightLogWriter(path, fsync_every=max(opts.fsync_every, 1))
    loop = FlightLoop(cfg, opts, dynamics, (ocp.x_min, ocp.x_max), controller, thrust_map, link, writer, profile)
    switch = sys.getswitchinterval()
    if opts.gil_switch_interval is not None:
        sys.setswitchinterval(opts.gil_switch_interval)
    previous_handler = install_sigint_counter(loop.on_sigint)
    try:
        return _connect_and_fly(loop, link, writer, opts.connect_timeout)
    finally:
        loop.shutdown()
        try:
            link.close(5.0)
        finally:
            writer.close()
            sys.setswitchinterval(switch)
            restore_sigint(previous_handler)


def _connect_and_fly(loop: FlightLoop, link: Link, writer: FlightLogWriter, connect_timeout: float) -> FlightResult:
    """Header, connection, the flight; an error is written to the log before it is raised."""
    try:
        loop.write_header()
        try:
            link.connect(connect_timeout)
        except KeyboardInterrupt:  # only outside the main thread's handler
            raise LinkError(f"connecting to {link.uri} interrupted by Ctrl-C") from None
        try:
            return loop.run()
        except CrazyMpcError as exc:
            writer.write({"type": "error", "message": str(exc)}, sync=True)
            raise
    except LinkError as exc:
        if writer.records <= 1:
            writer.write({"type": "error", "message": str(exc)}, sync=True)
        raise
