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

_PHASE_COLOURS = {
    "takeoff": "#fde7c3",
    "track": "#dceefb",
    "path": "#e8e2f7",
    "hold": "#d9f2d9",
    "land": "#f3dcf5",
}


def _phase_spans(log: FlightLog, t: np.ndarray) -> list[tuple[float, float, str]]:
    spans: list[tuple[float, float, str]] = []
    phases = [c.get("phase") for c in log.cycles]
    if not len(t):
        return spans
    start, current = t[0], phases[0]
    for ti, ph in zip(t[1:], phases[1:], strict=True):
        if ph != current:
            spans.append((start, ti, current))
            start, current = ti, ph
    spans.append((start, t[-1], current))
    return spans


def _shade(ax: Any, spans: list[tuple[float, float, str]], label: bool = False) -> None:
    seen: set[str] = set()
    for a, b, ph in spans:
        colour = _PHASE_COLOURS.get(ph)
        if colour is None:
            continue
        ax.axvspan(a, b, color=colour, alpha=0.6, lw=0, label=f"phase: {ph}" if label and ph not in seen else None)
        seen.add(ph)


def report_flight(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write PNG figures of a flight log into ``out_dir``; returns their paths.

    Figures: ``trajectory.png`` (3-D path and top view with take-off point and target),
    ``deviation.png`` (position deviation from the phase's target, per axis and norm, with the
    tolerance), ``setpoints.png`` (roll, pitch, yaw rate and thrust sent, with the input source),
    ``solve_times.png`` (solve time per cycle against the control period, and the thrust correction);
    for a path task also ``tracking.png`` (:func:`tracking_figure`: the reference against the flown
    path, top view and x, y, z over time, and the tracking error).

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
        ("trajectory.png", _trajectory_figure),
        ("deviation.png", _deviation_figure),
        ("setpoints.png", _setpoints_figure),
        ("solve_times.png", _solve_times_figure),
    )
    if any(c.get("p_ref") is not None for c in log.cycles):
        figures += (("tracking.png", tracking_figure),)
    paths = []
    for name, draw in figures:
        fig = draw(plt, log, head, title)
        paths.append(_save(fig, out / name))
    return paths


def _trajectory_figure(plt: Any, log: FlightLog, head: dict[str, Any], title: str) -> Any:
    """The 3-D path and the top view, with the start, take-off point, target (and its tolerance) and,
    when the view reaches it, the geofence."""
    x = log.column("x_meas")
    fig = plt.figure(figsize=(12, 5.5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.plot(x[:, 0], x[:, 1], x[:, 2], color="C0", label="measured path")
    tgt = head.get("target")
    tko = head.get("takeoff_point") or (log.start or {}).get("takeoff_point")
    if tgt is not None:
        ax3.scatter(*tgt, color="C3", s=60, marker="*", label=f"target {tuple(round(v, 2) for v in tgt)}")
    if tko is not None:
        ax3.scatter(*tko, color="C2", s=40, marker="^", label="take-off point")
    ax3.scatter(*x[0, :3], color="k", s=20, label="start")
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("3-D path")
    ax3.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(x[:, 0], x[:, 1], color="C0", label="measured path (top view)")
    ax2.scatter(x[0, 0], x[0, 1], color="k", s=15, zorder=3, label="start")
    if tgt is not None:
        ax2.scatter(tgt[0], tgt[1], color="C3", s=80, marker="*", zorder=3, label="target")
        tol = float(head.get("tol", 0.05))
        ax2.add_patch(plt.Circle((tgt[0], tgt[1]), tol, color="C3", fill=False, ls="--", label=f"tolerance {tol:g} m"))
    if tko is not None:
        ax2.scatter(tko[0], tko[1], color="C2", s=50, marker="^", zorder=3, label="take-off point")
    pts = [x[:, :2][np.isfinite(x[:, :2]).all(axis=1)]]
    pts += [np.atleast_2d(np.asarray(v, dtype=float)[:2]) for v in (tgt, tko) if v is not None]
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - 0.25, allp.max(axis=0) + 0.25
    _geofence_patch(plt, ax2, head, lo, hi)
    ax2.set_xlim(lo[0], hi[0])
    ax2.set_ylim(lo[1], hi[1])
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_aspect("equal", adjustable="box")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8, loc="best")
    ax2.set_title("top view")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _geofence_patch(plt: Any, ax: Any, head: dict[str, Any], lo: np.ndarray, hi: np.ndarray) -> None:
    """The geofence's (x, y) rectangle, only when the view ``[lo, hi]`` reaches it (a flight that went
    near or out of the fence)."""
    fence_lo, fence_hi = head.get("geofence_min"), head.get("geofence_max")
    if fence_lo and fence_hi and (np.any(lo < np.asarray(fence_lo[:2])) or np.any(hi > np.asarray(fence_hi[:2]))):
        ax.add_patch(
            plt.Rectangle(
                (fence_lo[0], fence_lo[1]),
                fence_hi[0] - fence_lo[0],
                fence_hi[1] - fence_lo[1],
                fill=False,
                color="0.3",
                ls=":",
                lw=1.5,
                label="geofence (x, y)",
            )
        )


def _deviation_figure(plt: Any, log: FlightLog, head: dict[str, Any], title: str) -> Any:
    """The position error from the phase's target per axis, and its norm against the tolerance."""
    t, x, target = log.column("t"), log.column("x_meas"), log.column("target")
    spans = _phase_spans(log, t)
    fig, axes = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    err = x[:, :3] - target
    for i, name in enumerate("xyz"):
        axes[0].plot(t, err[:, i], label=f"{name} - {name}_target")
    _shade(axes[0], spans, label=True)
    axes[0].set_ylabel("position error [m]")
    axes[0].legend(fontsize=8, ncol=4, loc="upper right")
    axes[0].grid(True, alpha=0.3)
    axes[0].set_title("position error from the phase's target (take-off point, then the task target)")
    dev = np.linalg.norm(err, axis=1)
    axes[1].semilogy(t, np.maximum(dev, 1e-4), color="k", label="|p - p_target|")
    tol = float(head.get("tol", 0.05))
    axes[1].axhline(tol, color="C3", ls="--", label=f"tolerance {tol:g} m")
    _shade(axes[1], spans)
    axes[1].set_xlabel("time since connect [s]")
    axes[1].set_ylabel("deviation [m]")
    axes[1].grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _setpoints_figure(plt: Any, log: FlightLog, head: dict[str, Any], title: str) -> Any:
    """Roll, pitch, yaw rate and thrust as sent, with the fallback input sources marked."""
    t = log.column("t")
    spans = _phase_spans(log, t)
    sp = [c.get("setpoint") or {} for c in log.cycles]
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    specs = [
        ("roll_deg", "roll [deg]"),
        ("pitch_deg", "pitch [deg]\n(+ = nose down)"),
        ("yawrate_deg_s", "yaw rate sent [deg/s]\n(= -CCW rate)"),
        ("thrust", "thrust command [-]"),
    ]
    sources = [c.get("source") for c in log.cycles]
    for ax, (key, label) in zip(axes, specs, strict=True):
        vals = np.array([np.nan if s.get(key) is None else s.get(key) for s in sp], dtype=float)
        ax.step(t, vals, where="post", color="C0", lw=1.2, label=f"{key} sent")
        _shade(ax, spans, label=key == "roll_deg")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for src, marker, colour in (
        ("previous_plan", "o", "C1"),
        ("hover", "s", "C3"),
        ("safe_land", "v", "C4"),
        ("blind_land", "x", "C5"),
    ):
        idx = [i for i, s in enumerate(sources) if s == src]
        if idx:
            vals = np.array([sp[i].get("thrust", np.nan) for i in idx], dtype=float)
            axes[3].scatter(t[idx], vals, s=14, marker=marker, color=colour, zorder=3, label=f"source: {src}")
    axes[0].legend(fontsize=8, ncol=5, loc="upper right")
    axes[3].legend(fontsize=8, ncol=5, loc="lower right")
    axes[3].set_xlabel("time since connect [s]")
    fig.suptitle(title + "\nsetpoints as passed to cf.commander.send_setpoint", fontsize=10)
    fig.tight_layout()
    return fig


def _solve_times_figure(plt: Any, log: FlightLog, head: dict[str, Any], title: str) -> Any:
    """The solve time per cycle against the control period (late and failed solves marked), and the
    online thrust correction."""
    t = log.column("t")
    spans = _phase_spans(log, t)
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    solve = 1e3 * log.column("solve_s")
    late = np.array([bool(c.get("late")) for c in log.cycles])
    ok = np.array([bool(c.get("solver_success")) for c in log.cycles])
    axes[0].plot(t, solve, ".", color="C0", ms=4, label="solve time")
    if late.any():
        axes[0].plot(
            t[late], solve[late], "o", mfc="none", color="C1", ms=7, label="not ready by its period's deadline"
        )
    failed = ~ok & np.isfinite(solve)
    if failed.any():
        axes[0].plot(t[failed], solve[failed], "x", color="C3", ms=7, label="solver failure")
    rate = head.get("rate_hz")
    if rate:
        axes[0].axhline(1e3 / float(rate), color="C3", ls="--", label=f"control period {1e3 / float(rate):.0f} ms")
    _shade(axes[0], spans, label=True)
    top = np.nanmax(np.r_[solve[np.isfinite(solve)], 1e3 / float(rate) if rate else 0.0, 1.0])
    axes[0].set_ylim(0.0, 1.45 * top)  # room for the legend
    axes[0].set_ylabel("solve wall time [ms]")
    axes[0].grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3, loc="upper right")
    corr = log.column("thrust_correction")
    axes[1].plot(t, corr, color="C2", label="thrust correction c (online estimate)")
    axes[1].axhline(1.0, color="0.5", ls=":", lw=1)
    axes[1].set_ylabel("thrust correction [-]")
    axes[1].set_xlabel("time since connect [s]")
    axes[1].grid(True, alpha=0.3)
    axes[1].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def tracking_figure(plt: Any, log: FlightLog, head: dict[str, Any], title: str) -> Any:
    """A path task: the reference against the flown path in the top view (the PATH phase; the error
    window drawn bold) and x, y, z over time (the logged target: the path's reference at each sample's
    time while the path is tracked, the phase's target otherwise), and the tracking error |p - p_ref|
    with its RMSE over the window (from the summary) and the bound."""
    t, x, target = log.column("t"), log.column("x_meas"), log.column("target")
    p_ref, path_t = log.column("p_ref"), log.column("path_t")
    spans = _phase_spans(log, t)
    path = head.get("path") or {}
    lo_t, hi_t = float(path.get("tracking_from", 0.0)), float(path.get("path_time", np.inf))
    on_path = np.isfinite(path_t)
    window = on_path & (path_t >= lo_t - 1e-9) & (path_t <= hi_t + 1e-9)
    summary = log.summary or {}
    fig = plt.figure(figsize=(14, 8))
    grid = fig.add_gridspec(4, 2, width_ratios=(1.0, 1.3))
    top = fig.add_subplot(grid[:, 0])
    top.plot(x[:, 0], x[:, 1], color="0.75", lw=1, label="flown (whole flight)")
    top.plot(p_ref[on_path, 0], p_ref[on_path, 1], "k--", lw=1.2, label="reference p_ref")
    top.plot(x[on_path, 0], x[on_path, 1], color="C0", lw=1, label="flown (path phase)")
    top.plot(x[window, 0], x[window, 1], color="C3", lw=1.6, label=f"flown, path time {lo_t:g}-{hi_t:g} s")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.legend(fontsize=8, loc="best")
    top.set_title(f"{path.get('name', 'path')}: top view")
    axes = [fig.add_subplot(grid[i, 1]) for i in range(4)]
    for i, name in enumerate("xyz"):
        ax = axes[i]
        ax.plot(t, target[:, i], "k--", lw=1.0, label="reference (path, else the phase's target)")
        ax.plot(t, x[:, i], color="C0", lw=1.0, label="flown")
        _shade(ax, spans, label=i == 0)
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3, loc="upper right")
    err = np.linalg.norm(x[:, :3] - p_ref, axis=1)
    axes[3].plot(t[on_path], 1e3 * err[on_path], color="C0", lw=1.0, label="|p - p_ref|")
    axes[3].plot(t[window], 1e3 * err[window], color="C3", lw=1.2, label="in the error window")
    rmse, bound = summary.get("tracking_rmse_m"), summary.get("tracking_bound_m") or path.get("bound")
    if rmse is not None:
        axes[3].axhline(1e3 * rmse, color="C3", ls=":", label=f"RMSE {1e3 * rmse:.1f} mm")
    if bound is not None:
        axes[3].axhline(1e3 * float(bound), color="C1", ls="--", label=f"bound {1e3 * float(bound):.0f} mm")
    _shade(axes[3], spans)
    axes[3].set_ylabel("tracking error [mm]")
    axes[3].set_xlabel("time since connect [s]")
    axes[3].grid(True, alpha=0.3)
    axes[3].legend(fontsize=7, ncol=4, loc="upper right")
    for ax in axes[:3]:
        ax.sharex(axes[3])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
