"""The figures of a flight log (matplotlib; the caller picks the backend): what ``report-flight`` draws.

Each figure function takes ``(plt, log, header, title)``: the pyplot module, a
:class:`crazympc.crazyflie.flightlog.FlightLog` (read by name: ``log.column``, ``log.cycles``,
``log.summary``: :class:`FlightRecords`), its header record and a title line, and returns the figure.
:func:`crazympc.crazyflie.flightlog.report_flight` chooses and saves them.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class FlightRecords(Protocol):
    """What the figures read of a flight log (:class:`crazympc.crazyflie.flightlog.FlightLog`)."""

    cycles: list[dict[str, Any]]
    summary: dict[str, Any] | None

    def column(self, key: str) -> np.ndarray:
        """One numeric field of every cycle (``None`` -> NaN; lists become rows)."""
        ...


PHASE_COLOURS = {
    "takeoff": "#fde7c3",
    "track": "#dceefb",
    "path": "#e8e2f7",
    "hold": "#d9f2d9",
    "land": "#f3dcf5",
}


def phase_spans(log: FlightRecords, t: np.ndarray) -> list[tuple[float, float, str]]:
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


def shade(ax: Any, spans: list[tuple[float, float, str]], label: bool = False) -> None:
    seen: set[str] = set()
    for a, b, ph in spans:
        colour = PHASE_COLOURS.get(ph)
        if colour is None:
            continue
        ax.axvspan(a, b, color=colour, alpha=0.6, lw=0, label=f"phase: {ph}" if label and ph not in seen else None)
        seen.add(ph)


def trajectory_figure(plt: Any, log: FlightRecords, head: dict[str, Any], title: str) -> Any:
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


def deviation_figure(plt: Any, log: FlightRecords, head: dict[str, Any], title: str) -> Any:
    """The position error from the phase's target per axis, and its norm against the tolerance."""
    t, x, target = log.column("t"), log.column("x_meas"), log.column("target")
    spans = phase_spans(log, t)
    fig, axes = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    err = x[:, :3] - target
    for i, name in enumerate("xyz"):
        axes[0].plot(t, err[:, i], label=f"{name} - {name}_target")
    shade(axes[0], spans, label=True)
    axes[0].set_ylabel("position error [m]")
    axes[0].legend(fontsize=8, ncol=4, loc="upper right")
    axes[0].grid(True, alpha=0.3)
    axes[0].set_title("position error from the phase's target (take-off point, then the task target)")
    dev = np.linalg.norm(err, axis=1)
    axes[1].semilogy(t, np.maximum(dev, 1e-4), color="k", label="|p - p_target|")
    tol = float(head.get("tol", 0.05))
    axes[1].axhline(tol, color="C3", ls="--", label=f"tolerance {tol:g} m")
    shade(axes[1], spans)
    axes[1].set_xlabel("time since connect [s]")
    axes[1].set_ylabel("deviation [m]")
    axes[1].grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def setpoints_figure(plt: Any, log: FlightRecords, head: dict[str, Any], title: str) -> Any:
    """Roll, pitch, yaw rate and thrust as sent, with the fallback input sources marked."""
    t = log.column("t")
    spans = phase_spans(log, t)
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
        shade(ax, spans, label=key == "roll_deg")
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


def solve_times_figure(plt: Any, log: FlightRecords, head: dict[str, Any], title: str) -> Any:
    """The solve time per cycle against the control period (late and failed solves marked), and the
    online thrust correction."""
    t = log.column("t")
    spans = phase_spans(log, t)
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
    shade(axes[0], spans, label=True)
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


def tracking_figure(plt: Any, log: FlightRecords, head: dict[str, Any], title: str) -> Any:
    """A path task: the reference against the flown path in the top view (the PATH phase; the error
    window drawn bold) and x, y, z over time (the logged target: the path's reference at each sample's
    time while the path is tracked, the phase's target otherwise), and the tracking error |p - p_ref|
    with its RMSE over the window (from the summary) and the bound."""
    t, x, target = log.column("t"), log.column("x_meas"), log.column("target")
    p_ref, path_t = log.column("p_ref"), log.column("path_t")
    spans = phase_spans(log, t)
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
        shade(ax, spans, label=i == 0)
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
    shade(axes[3], spans)
    axes[3].set_ylabel("tracking error [mm]")
    axes[3].set_xlabel("time since connect [s]")
    axes[3].grid(True, alpha=0.3)
    axes[3].legend(fontsize=7, ncol=4, loc="upper right")
    for ax in axes[:3]:
        ax.sharex(axes[3])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def adaptation_figure(plt: Any, log: FlightRecords, head: dict[str, Any], title: str) -> Any:
    """What adapted in flight: the online thrust correction ``c`` with its window estimate, the
    offset-free disturbance estimate ``d`` (world frame) when the flight ran the estimator, and the
    thrust scale the two imply together at hover, ``k = g / (c (g - d_z))`` (the vehicle's force per
    command over its mass relative to the model's: the model's hover force ``m (g - d_z)`` times ``c``
    holds it), against the profile's identified thrust scale when there is one. The motor lag is not
    estimated online: the one the predictions used is named."""
    t = log.column("t")
    spans = phase_spans(log, t)
    ad = head.get("adaptation") or {}
    gravity = float(ad.get("gravity") or 9.81)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True)
    corr, est = log.column("thrust_correction"), log.column("thrust_estimate")
    axes[0].plot(t, corr, color="C2", label="thrust correction c (applied)")
    if np.isfinite(est).any():
        axes[0].plot(t, est, ".", color="C1", ms=2.5, label="window estimate 1/rho (its target)")
    axes[0].axhline(1.0, color="0.5", ls=":", lw=1)
    shade(axes[0], spans, label=True)
    axes[0].set_ylabel("thrust correction [-]")
    axes[0].legend(fontsize=8, ncol=4, loc="lower right")
    dist = log.column("disturbance")
    have_d = dist.ndim == 2 and np.isfinite(dist).any()
    if have_d:
        for i, name in enumerate("xyz"):
            axes[1].plot(t, dist[:, i], color=f"C{i}", label=f"d_{name}")
        d_z = dist[:, 2]
    else:
        axes[1].text(
            0.5,
            0.5,
            "no disturbance estimate in this flight (prediction.offset_free off)",
            transform=axes[1].transAxes,
            ha="center",
            va="center",
            color="0.4",
        )
        d_z = np.zeros_like(t)
    axes[1].axhline(0.0, color="0.5", ls=":", lw=1)
    shade(axes[1], spans)
    axes[1].set_ylabel("disturbance estimate\n[m/s^2, world]")
    if have_d:
        axes[1].legend(fontsize=8, ncol=3, loc="upper right")
    with np.errstate(divide="ignore", invalid="ignore"):
        implied = gravity / (corr * (gravity - d_z))
    axes[2].plot(t, implied, color="k", lw=1.2, label="g / (c (g - d_z)): the thrust scale c and d imply")
    profile = head.get("profile") or {}
    if profile.get("thrust_scale") is not None:
        axes[2].axhline(float(profile["thrust_scale"]), color="C3", ls="--", label="the profile's thrust scale")
    axes[2].axhline(1.0, color="0.5", ls=":", lw=1)
    shade(axes[2], spans)
    axes[2].set_ylabel("implied thrust scale [-]")
    finite = implied[np.isfinite(implied)]
    if finite.size:
        lo, hi = np.percentile(finite, [1, 99])
        axes[2].set_ylim(min(lo, 0.95) - 0.05, max(hi, 1.05) + 0.05)
    axes[2].legend(fontsize=8, loc="upper right")
    axes[2].set_xlabel("time since connect [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    lag = ad.get("motor_time_constant")
    lag_text = "" if lag is None else f"; motor lag fixed at {1e3 * float(lag):.0f} ms (no online lag estimate)"
    fig.suptitle(f"{title}\nadaptation in flight{lag_text}", fontsize=10)
    fig.tight_layout()
    return fig
