"""The flight log (JSON lines, crash-safe) and its report (PNG plots).

One line per record: a ``header`` (configuration, options, versions), one ``cycle`` per control period
(time, measured and predicted state, the plan's first input and first node, the setpoint sent, solve
time and status, input source, supervisor phase, transitions and events with their reasons), and a
``summary`` at the end. Every line is flushed as written and ``os.fsync`` ed every few cycles and at
every transition, so a crash loses nothing already written but the line being written;
:func:`read_flight_log` tolerates that truncated last line. Numbers that are not finite are written as
``null`` (strict JSON).

:func:`report_flight` turns a log into PNG figures (matplotlib, Agg backend).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from crazympc.crazyflie import flightfigures as figs
from crazympc.errors import ConfigError
from crazympc.records import jsonable

LOG_FORMAT_VERSION = 1


class FlightLogWriter:
    """Appends records to a JSON-lines file, flushed at once, fsync'ed every ``fsync_every`` records.

    Args:
        path: The log file (created with its folder; an existing file is replaced).
        fsync_every: Records between two ``os.fsync`` calls.

    Raises:
        ConfigError: the file cannot be created.
    """

    def __init__(self, path: str | Path, fsync_every: int = 10):
        if isinstance(fsync_every, bool) or not isinstance(fsync_every, int) or fsync_every < 1:
            raise ConfigError(f"fsync_every = {fsync_every!r} must be a positive integer")
        self.path = Path(path)
        self.fsync_every = fsync_every
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: TextIO | None = open(self.path, "w", encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"flight log {str(self.path)!r} cannot be created: {exc.strerror}") from None
        self._unsynced = 0
        self.records = 0

    def write(self, record: dict[str, Any], sync: bool = False) -> None:
        """Write one record as one line (a single ``write`` call), flush, and fsync when due or asked."""
        f = self._file
        if f is None:
            raise ConfigError(f"flight log {str(self.path)!r} is closed")
        line = json.dumps(jsonable(record), allow_nan=False, separators=(",", ":")) + "\n"
        f.write(line)
        f.flush()
        self.records += 1
        self._unsynced += 1
        if sync or self._unsynced >= self.fsync_every:
            self.sync()

    def sync(self) -> None:
        """``os.fsync`` the file."""
        f = self._file
        if f is None:
            return
        f.flush()
        os.fsync(f.fileno())
        self._unsynced = 0

    def close(self) -> None:
        """Flush, fsync and close (idempotent)."""
        if self._file is None:
            return
        try:
            self.sync()
        finally:
            self._file.close()
            self._file = None

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class FlightLog:
    """A flight log as read back.

    Attributes:
        path: The file.
        header: The header record (``None`` if the file is empty).
        cycles: The cycle records in order.
        summary: The summary record (``None`` if the flight did not finish writing it).
        truncated: The last line was incomplete and was skipped.
        start: The start record (first state, take-off point), ``None`` if the flight never started.
        errors: Messages of error records.
    """

    path: Path
    header: dict[str, Any] | None
    cycles: list[dict[str, Any]]
    summary: dict[str, Any] | None
    truncated: bool
    start: dict[str, Any] | None = None
    errors: tuple[str, ...] = ()

    def column(self, key: str) -> np.ndarray:
        """One numeric field of every cycle as an array (``None`` -> NaN; lists become rows)."""
        rows = [c.get(key) for c in self.cycles]
        width = next((len(r) for r in rows if isinstance(r, list)), None)
        if width is None:
            return np.array([np.nan if r is None else r for r in rows], dtype=float)
        return np.array(
            [[np.nan if v is None else v for v in r] if isinstance(r, list) else [np.nan] * width for r in rows],
            dtype=float,
        ).reshape(len(rows), width)

    def transitions(self) -> list[dict[str, Any]]:
        """Every transition recorded in the cycles, in order."""
        return [tr for c in self.cycles for tr in c.get("transitions", [])]


def read_flight_log(path: str | Path) -> FlightLog:
    """Read a flight log, skipping an incomplete last line (a crash while writing it).

    Raises:
        ConfigError: the file cannot be read, or a line other than the last is not a JSON object.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"flight log {str(p)!r} cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError:
        text = p.read_bytes().decode("utf-8", errors="replace")
    lines = text.split("\n")
    truncated = False
    if lines and lines[-1] == "":
        lines.pop()
    elif lines:
        truncated = True  # no final newline: the last line may be cut
    header, summary, start, cycles, errors = None, None, None, [], []
    for i, line in enumerate(lines):
        last = i == len(lines) - 1
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict):
                raise ValueError("not an object")
        except ValueError:
            if last:
                truncated = True
                break
            raise ConfigError(f"flight log {str(p)!r}: line {i + 1} is not a JSON object") from None
        else:
            if last and truncated:
                truncated = False  # a complete object that only lacks its newline
        kind = rec.get("type")
        if kind == "header":
            header = rec
        elif kind == "summary":
            summary = rec
        elif kind == "cycle":
            cycles.append(rec)
        elif kind == "start":
            start = rec
        elif kind == "error":
            errors.append(str(rec.get("message", "")))
    return FlightLog(p, header, cycles, summary, truncated, start, tuple(errors))


# ---- the report -----------------------------------------------------------------------------------


def report_flight(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write PNG figures of a flight log into ``out_dir``; returns their paths.

    Figures: ``trajectory.png`` (3-D path and top view with take-off point and target),
    ``deviation.png`` (position deviation from the phase's target, per axis and norm, with the
    tolerance), ``setpoints.png`` (roll, pitch, yaw rate and thrust sent, with the input source),
    ``solve_times.png`` (solve time per cycle against the control period, and the thrust correction),
    ``adaptation.png`` (:func:`~crazympc.crazyflie.flightfigures.adaptation_figure`: the online thrust
    correction, the disturbance estimate, the thrust scale they imply); for a path task also
    ``tracking.png`` (:func:`~crazympc.crazyflie.flightfigures.tracking_figure`: the reference against
    the flown path, top view and x, y, z over time, and the tracking error).

    Raises:
        ConfigError: unreadable log, or a log without cycles.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = read_flight_log(log_path)
    if not log.cycles:
        raise ConfigError(f"flight log {str(log_path)!r} has no cycles to plot")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    head = log.header or {}
    title = (
        f"{head.get('method', '?')} / {head.get('task', '?')} / {head.get('preset', '?')} at "
        f"{head.get('rate_hz', '?')} Hz — {head.get('uri', '')}"
    )
    figures: tuple[tuple[str, Any], ...] = (
        ("trajectory.png", figs.trajectory_figure),
        ("deviation.png", figs.deviation_figure),
        ("setpoints.png", figs.setpoints_figure),
        ("solve_times.png", figs.solve_times_figure),
        ("adaptation.png", figs.adaptation_figure),
    )
    if any(c.get("p_ref") is not None for c in log.cycles):
        figures += (("tracking.png", figs.tracking_figure),)
    paths = []
    for name, draw in figures:
        fig = draw(plt, log, head, title)
        paths.append(_save(fig, out / name))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
