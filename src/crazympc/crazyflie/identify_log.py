"""A flight or calibration log reduced to what identification fits: the setpoints sent and the state
samples received, with their times, and the model the flight flew with.

Times are on the flight's clock, s: a setpoint's ``t_sent`` is its cycle's time; a state sample's
``t_arrived`` is its cycle's time minus the sample's age (when it reached the flight loop). With a
one-way transport delay ``latency`` a setpoint takes effect at ``t_sent + latency`` and a sample was
measured at ``t_arrived - latency`` (:mod:`crazympc.crazyflie.identify`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crazympc.crazyflie.flightlog import FlightLog
from crazympc.errors import CrazyMpcError
from crazympc.params import QuadParams, load_params
from crazympc.setpoint import ThrustMap

__all__ = ["IdentificationError", "LogData", "log_data"]


class IdentificationError(CrazyMpcError, ValueError):
    """The logs cannot be identified from (no airborne samples, unreadable setpoints)."""


@dataclass(frozen=True)
class LogData:
    """One log's setpoints and samples.

    Attributes:
        path: The log file.
        t_sent: Times the setpoints were sent (m,), s.
        setpoints: (m, 4): roll deg, pitch deg (cflib's sign: positive = nose down), yaw rate deg/s
            (as sent), base thrust command, as ``send_setpoint`` took them.
        t_arrived: Times the state samples reached the flight loop (n,), s, strictly increasing.
        x: The samples' 13-states (n, 13) (body velocity and rates, as the flight saw them).
        thrust_map: The map the flight turned forces into commands with (the log's header).
        params: The model the flight flew (its parameter set, with the header's model mass).
        link_latency: The flight's assumed one-way delay (``flight.link_latency``; 0 for a calibration).
    """

    path: str
    t_sent: np.ndarray
    setpoints: np.ndarray
    t_arrived: np.ndarray
    x: np.ndarray
    thrust_map: ThrustMap
    params: QuadParams
    link_latency: float


def _model(log: FlightLog) -> tuple[ThrustMap, QuadParams]:
    """The thrust map the flight sent its commands with and the model it flew (mass and gravity of the
    header when it names them: a calibration's)."""
    h = log.header or {}
    tm = h.get("thrust_map")
    try:
        thrust_map = ThrustMap(**tm) if isinstance(tm, dict) else ThrustMap(h.get("preset") or "fw_2025_09")
        cfg = h.get("config") or {}
        name = h.get("params_set") or (cfg.get("params") or {}).get("set", "seed_corrected")
        params = load_params(name)
        if "model_mass" in h:
            params = params.with_values(mass=float(h["model_mass"]), gravity=float(h.get("gravity", params.gravity)))
    except (TypeError, ValueError) as exc:
        raise IdentificationError(f"flight log {str(log.path)!r}: header unreadable: {exc}") from None
    return thrust_map, params


def log_data(log: FlightLog) -> LogData:
    """The setpoints and state samples of one log.

    Raises:
        IdentificationError: fewer than 3 cycles with a state and a setpoint, or an unreadable header.
    """
    thrust_map, params = _model(log)
    opts = (log.header or {}).get("options") or {}
    t_sent, sps, t_arr, xs = [], [], [], []
    for c in log.cycles:
        sp = c.get("setpoint")
        if not isinstance(sp, dict) or sp.get("thrust") is None or c.get("t") is None:
            continue
        t_sent.append(float(c["t"]))
        sps.append([float(sp.get(k) or 0.0) for k in ("roll_deg", "pitch_deg", "yawrate_deg_s", "thrust")])
        xm = c.get("x_meas")
        if xm is not None and None not in xm:
            t_arr.append(float(c["t"]) - float(c.get("state_age") or 0.0))
            xs.append(np.asarray(xm, dtype=float))
    if len(xs) < 3:
        raise IdentificationError(f"flight log {str(log.path)!r} has fewer than 3 cycles with a state and a setpoint")
    t_unique, idx = np.unique(np.asarray(t_arr), return_index=True)
    return LogData(
        path=str(log.path),
        t_sent=np.asarray(t_sent),
        setpoints=np.asarray(sps, dtype=float),
        t_arrived=t_unique,
        x=np.asarray(xs)[idx],
        thrust_map=thrust_map,
        params=params,
        link_latency=float(opts.get("link_latency", 0.0) or 0.0),
    )
