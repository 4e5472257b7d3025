"""The study's figures (matplotlib, Agg), each made from the study's CSV files only.

Colours: multiple shooting blue, collocation red, in every figure; backends differ by marker and line
style. Each function returns the PNG's path, or None when the data it needs are absent.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from crazympc.experiments.reporting import num, read_csv

METHOD_COLOUR = {"dms": "#1f77b4", "dc": "#d62728"}
#: Multiple shooting drawn wider, under collocation: where both give the same curve, both stay visible.
METHOD_WIDTH = {"dms": 2.6, "dc": 1.2}
METHOD_NAME = {"dms": "multiple shooting (RK4)", "dc": "collocation (Gauss-Legendre 2)"}
BACKEND_STYLE = {
    "baseline": ("o", "-"),
    "baseline-opti": ("P", "-"),
    "ipopt": ("s", "--"),
    "fatrop": ("^", "-."),
    "sqp": ("D", ":"),
    "rti": ("v", (0, (1, 1))),
}
BACKEND_NAME = {
    "baseline": "report's method (SX nlpsol/IPOPT, as its authors ran it)",
    "baseline-opti": "report's method, Opti/MX form",
    "ipopt": "IPOPT",
    "fatrop": "FATROP",
    "sqp": "SQP-HPIPM",
    "rti": "RTI-HPIPM (1 iteration)",
}
DPI = 110


def _finish(fig, path: Path, drawn: bool) -> Path | None:
    """Save a figure that has data (and return its path); close an empty one (None)."""
    if drawn:
        return _save(fig, path)
    plt.close(fig)
    return None


def _legend(ax, **kw) -> None:
    """A legend, when the axes have labelled artists."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _series(rows, method, backend, x_key, fixed_key, fixed_val):
    pts = [
        r
        for r in rows
        if r["method"] == method
        and r["backend"] == backend
        and num(r["median_ms"]) is not None
        and abs(float(r[fixed_key]) - fixed_val) < 1e-12
    ]
    pts.sort(key=lambda r: float(r[x_key]))
    x = np.array([float(r[x_key]) for r in pts])
    med = np.array([float(r["median_ms"]) for r in pts])
    lo = np.array([float(r["min_ms"]) for r in pts])
    hi = np.array([float(r["max_ms"]) for r in pts])
    return x, med, lo, hi


def _failed_points(rows, method, backend, x_key, fixed_key, fixed_val) -> np.ndarray:
    """(x, median ms) of the points where some repeat did not succeed."""
    pts = [
        (float(r[x_key]), float(r["median_ms"]))
        for r in rows
        if r["method"] == method
        and r["backend"] == backend
        and num(r["median_ms"]) is not None
        and abs(float(r[fixed_key]) - fixed_val) < 1e-12
        and int(r["successes"]) < int(r["repeats"])
    ]
    return np.array(pts).reshape(-1, 2)


def _solve_time_axes(ax, rows, x_key, fixed_key, fixed_val, backends):
    for method in ("dms", "dc"):
        for b in backends:
            x, med, lo, hi = _series(rows, method, b, x_key, fixed_key, fixed_val)
            if not len(x):
                continue
            marker, ls = BACKEND_STYLE[b]
            bad = _failed_points(rows, method, b, x_key, fixed_key, fixed_val)
            if len(bad):
                ax.plot(bad[:, 0], bad[:, 1], "kx", markersize=8, zorder=5)
            ax.errorbar(
                x,
                med,
                yerr=[med - lo, hi - med],
                color=METHOD_COLOUR[method],
                marker=marker,
                linestyle=ls,
                markersize=4,
                capsize=2,
                linewidth=1.2,
                label=f"{method.upper()} {BACKEND_NAME[b]}",
            )
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)


def fig_solve_time_vs_N(open_loop_csv: Path, out: Path, h_values, backends) -> Path | None:
    rows = read_csv(open_loop_csv)
    if not rows:
        return None
    fig, axes = plt.subplots(1, len(h_values), figsize=(5.2 * len(h_values), 4.2), squeeze=False, sharey=True)
    for ax, h in zip(axes[0], h_values, strict=True):
        _solve_time_axes(ax, rows, "N", "h_s", h, backends)
        ax.set_xscale("log", base=2)
        Ns = sorted({int(float(r["N"])) for r in rows})
        ax.set_xticks(Ns, [str(n) for n in Ns])
        ax.minorticks_off()
        ax.set_xlabel("horizon length N")
        ax.set_title(f"h = {h:g} s")
    axes[0][0].set_ylabel("solve time per NLP, ms (median, min-max)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    # Below the axes' labels: one row per five entries.
    fig.legend(handles, labels, loc="upper center", ncol=5, fontsize=8, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle("Fig. 3: solve time vs horizon length (first set-point NLP; x: some repeats failed)")
    return _save(fig, out / "fig3_solve_time_vs_N.png")


def fig_solve_time_vs_h(open_loop_csv: Path, out: Path, N: int, backends) -> Path | None:
    rows = read_csv(open_loop_csv)
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    _solve_time_axes(ax, rows, "h_s", "N", N, backends)
    ax.set_xlabel("time step h, s")
    ax.set_ylabel("solve time per NLP, ms (median, min-max)")
    _legend(ax, fontsize=7, ncol=2, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(f"Fig. 5: solve time vs time step, N = {N} (x: some repeats failed)")
    return _save(fig, out / "fig5_solve_time_vs_h.png")


def fig_open_loop_deviation(dev_csv: Path, out: Path, h_values, backend: str = "ipopt") -> Path | None:
    rows = [r for r in read_csv(dev_csv) if r["backend"] == backend]
    if not rows:
        return None
    Ns = sorted({int(r["N"]) for r in rows})
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(2, len(h_values), figsize=(5.2 * len(h_values), 6.4), squeeze=False, sharey=True)
    for i, method in enumerate(("dms", "dc")):
        for j, h in enumerate(h_values):
            ax = axes[i][j]
            for n_i, N in enumerate(Ns):
                pts = [
                    r for r in rows if r["method"] == method and int(r["N"]) == N and abs(float(r["h_s"]) - h) < 1e-12
                ]
                if not pts:
                    continue
                t = [float(r["t_s"]) for r in pts]
                d = [num(r["deviation_m"]) for r in pts]
                ax.plot(
                    t, [np.nan if v is None else v for v in d], color=cmap(n_i / max(len(Ns) - 1, 1)), label=f"N = {N}"
                )
            ax.axhline(0.05, color="grey", linestyle=":", linewidth=1)
            ax.set_title(f"{METHOD_NAME[method]}, h = {h:g} s", color=METHOD_COLOUR[method], fontsize=10)
            ax.set_xlabel("time along the open-loop solution, s")
            ax.grid(True, alpha=0.3)
        axes[i][0].set_ylabel("position deviation from reference, m")
    _legend(axes[0][-1], fontsize=8)
    fig.suptitle(f"Fig. 4: deviation along the open-loop solution ({backend.upper()}), dotted: 0.05 m")
    fig.tight_layout()
    return _save(fig, out / "fig4_open_loop_deviation.png")


def _traj(study: Path, cl_rows, preset, task, method, backend):
    r = next(
        (
            r
            for r in cl_rows
            if (r["preset"], r["task"], r["method"], r["backend"]) == (preset, task, method, backend)
            and r["trajectory"]
        ),
        None,
    )
    if r is None:
        return None, None
    path = study / r["trajectory"]
    sp = study / r["setpoints"] if r["setpoints"] else None
    if not path.is_file():
        return None, None
    return read_csv(path), (read_csv(sp) if sp and sp.is_file() else None)


def _col(rows, name):
    return np.array([np.nan if num(r.get(name)) is None else float(r[name]) for r in rows])


def fig_trajectory_3d(study: Path, cl_csv: Path, out: Path, presets) -> Path | None:
    cl = read_csv(cl_csv)
    fig = plt.figure(figsize=(5.5 * len(presets), 5))
    drawn = False
    for j, preset in enumerate(presets):
        ax = fig.add_subplot(1, len(presets), j + 1, projection="3d")
        for method in ("dms", "dc"):
            for backend, ls, lw in (("ipopt", "-", 1.8), ("rti", ":", 1.2)):
                rows, _ = _traj(study, cl, preset, "setpoint", method, backend)
                if not rows:
                    continue
                drawn = True
                ax.plot(
                    _col(rows, "px"),
                    _col(rows, "py"),
                    _col(rows, "pz"),
                    color=METHOD_COLOUR[method],
                    linestyle=ls,
                    linewidth=lw * METHOD_WIDTH[method] / 1.8,
                    label=f"{method.upper()} {BACKEND_NAME[backend]}",
                )
        ax.scatter([0], [0], [0], color="k", marker="o", label="start")
        ax.scatter([-0.5], [0.5], [0.5], color="k", marker="*", s=80, label="target")
        ax.set_xlabel("x, m")
        ax.set_ylabel("y, m")
        ax.set_zlabel("z, m")
        ax.set_title(f"{preset} configuration")
        _legend(ax, fontsize=7, loc="upper left")
    fig.suptitle("Fig. 6: closed-loop set-point trajectories")
    return _finish(fig, out / "fig6_trajectory_3d.png", drawn)


def fig_deviation(study: Path, cl_csv: Path, out: Path, presets) -> Path | None:
    cl = read_csv(cl_csv)
    fig, axes = plt.subplots(2, len(presets), figsize=(5.5 * len(presets), 6.5), squeeze=False)
    drawn = False
    for j, preset in enumerate(presets):
        for method in ("dms", "dc"):
            for backend, ls in (("ipopt", "-"), ("rti", ":")):
                rows, _ = _traj(study, cl, preset, "setpoint", method, backend)
                if not rows:
                    continue
                drawn = True
                d = _col(rows, "deviation_m")
                lab = f"{method.upper()} {BACKEND_NAME[backend]}"
                kw = {"color": METHOD_COLOUR[method], "linestyle": ls, "linewidth": METHOD_WIDTH[method], "label": lab}
                axes[0][j].plot(np.arange(len(d)), d, **kw)
                axes[1][j].plot(_col(rows, "t_s"), d, **kw)
        for i, xl in enumerate(("controller step", "time, s")):
            ax = axes[i][j]
            ax.axhline(0.05, color="grey", linestyle="--", linewidth=1)
            ax.set_xlabel(xl)
            ax.set_ylabel("position deviation, m")
            ax.grid(True, alpha=0.3)
        axes[0][j].set_title(f"{preset} configuration")
        _legend(axes[0][j], fontsize=7)
    fig.suptitle("Fig. 7: deviation from the reference (dashed: the 0.05 m tolerance)")
    fig.tight_layout()
    return _finish(fig, out / "fig7_deviation.png", drawn)


def fig_motor_speeds(study: Path, cl_csv: Path, out: Path, presets) -> Path | None:
    cl = read_csv(cl_csv)
    fig, axes = plt.subplots(len(presets), 2, figsize=(11, 3.4 * len(presets)), squeeze=False, sharey=True)
    drawn = False
    motor_ls = ("-", "--", "-.", ":")
    for i, preset in enumerate(presets):
        for j, method in enumerate(("dms", "dc")):
            ax = axes[i][j]
            rows, _ = _traj(study, cl, preset, "setpoint", method, "ipopt")
            if rows:
                drawn = True
                rows = rows[:-1]  # the last state has no input
                for m in range(4):
                    ax.step(
                        np.arange(len(rows)),
                        _col(rows, f"u{m + 1}"),
                        where="post",
                        color=METHOD_COLOUR[method],
                        linestyle=motor_ls[m],
                        alpha=0.55 + 0.15 * m,
                        label=f"motor {m + 1}",
                    )
            ax.set_title(f"({'ab'[j]}) {METHOD_NAME[method]}, {preset}", fontsize=10)
            ax.set_xlabel("controller step")
            ax.set_ylabel("motor speed, krpm")
            ax.grid(True, alpha=0.3)
            _legend(ax, fontsize=7, ncol=4)
    fig.suptitle("Fig. 8: optimal motor speeds applied (IPOPT)")
    fig.tight_layout()
    return _finish(fig, out / "fig8_motor_speeds.png", drawn)


def fig_setpoints(study: Path, cl_csv: Path, out: Path, presets) -> Path | None:
    cl = read_csv(cl_csv)
    fig, axes = plt.subplots(3, len(presets), figsize=(5.5 * len(presets), 8), squeeze=False)
    drawn = False
    for j, preset in enumerate(presets):
        for method in ("dms", "dc"):
            _, sps = _traj(study, cl, preset, "setpoint", method, "ipopt")
            if not sps:
                continue
            drawn = True
            k = np.arange(len(sps))
            c, lw = METHOD_COLOUR[method], METHOD_WIDTH[method]
            axes[0][j].plot(k, _col(sps, "roll_deg"), color=c, linewidth=lw, label=f"{method.upper()} roll")
            axes[0][j].plot(
                k, _col(sps, "pitch_deg"), color=c, linewidth=lw, linestyle="--", label=f"{method.upper()} pitch"
            )
            axes[1][j].plot(k, _col(sps, "yawrate_deg_s"), color=c, linewidth=lw, label=method.upper())
            axes[2][j].plot(k, _col(sps, "thrust"), color=c, linewidth=lw, label=method.upper())
        for i, (ylab, t) in enumerate(
            (
                ("roll / pitch setpoint, deg", "(a) roll and pitch"),
                ("yaw-rate setpoint, deg/s", "(b) yaw rate"),
                ("thrust command (0-65535)", "(c) thrust"),
            )
        ):
            ax = axes[i][j]
            ax.set_ylabel(ylab)
            ax.set_xlabel("controller step")
            ax.set_title(f"{t}, {preset}", fontsize=10)
            ax.grid(True, alpha=0.3)
            _legend(ax, fontsize=7)
    fig.suptitle("Fig. 9: setpoints that would be sent to the drone (cflib send_setpoint convention)")
    fig.tight_layout()
    return _finish(fig, out / "fig9_setpoints.png", drawn)


def fig_hover(study: Path, cl_csv: Path, out: Path, presets, tasks) -> Path | None:
    cl = read_csv(cl_csv)
    hover_tasks = [t for t in tasks if t != "setpoint"]
    if not hover_tasks:
        return None
    fig, axes = plt.subplots(1, len(hover_tasks), figsize=(5.5 * len(hover_tasks), 4), squeeze=False)
    drawn = False
    for j, task in enumerate(hover_tasks):
        ax = axes[0][j]
        for preset, ls in zip(presets, ("-", "--", ":"), strict=False):
            for method in ("dms", "dc"):
                rows, _ = _traj(study, cl, preset, task, method, "ipopt")
                if not rows:
                    continue
                drawn = True
                ax.plot(
                    _col(rows, "t_s"),
                    _col(rows, "deviation_m"),
                    color=METHOD_COLOUR[method],
                    linestyle=ls,
                    linewidth=METHOD_WIDTH[method],
                    label=f"{method.upper()} {preset}",
                )
        ax.set_xlabel("time, s")
        ax.set_ylabel("position deviation, m")
        ax.set_title(f"task {task} (IPOPT)")
        ax.grid(True, alpha=0.3)
        _legend(ax, fontsize=8)
    fig.suptitle("Fig. 10: hover")
    fig.tight_layout()
    return _finish(fig, out / "fig10_hover.png", drawn)


def fig_step_times(study: Path, cl_csv: Path, out: Path, presets, backends) -> Path | None:
    cl = read_csv(cl_csv)
    fig, axes = plt.subplots(1, len(presets), figsize=(6 * len(presets), 4.2), squeeze=False, sharey=True)
    drawn = False
    for j, preset in enumerate(presets):
        ax = axes[0][j]
        data, labels, colours = [], [], []
        for method in ("dms", "dc"):
            for b in backends:
                rows, _ = _traj(study, cl, preset, "setpoint", method, b)
                if not rows:
                    continue
                rows = rows[:-1]
                ms = _col(rows, "wall_ms") + np.nan_to_num(_col(rows, "prepare_ms"))
                ms = ms[np.isfinite(ms)]
                if not len(ms):
                    continue
                data.append(ms)
                labels.append(f"{method.upper()}\n{b}")
                colours.append(METHOD_COLOUR[method])
        if data:
            drawn = True
            bp = ax.boxplot(data, patch_artist=True, showfliers=True, whis=(5, 95))
            ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
            for patch, c in zip(bp["boxes"], colours, strict=True):
                patch.set_facecolor(c)
                patch.set_alpha(0.35)
        ax.set_yscale("log")
        ax.set_ylabel("step time, ms (box: quartiles, whiskers: 5-95 %)")
        ax.set_title(f"set-point task, {preset} configuration")
        ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.suptitle("Fig. 11: closed-loop step time per backend")
    fig.tight_layout()
    return _finish(fig, out / "fig11_step_times.png", drawn)
