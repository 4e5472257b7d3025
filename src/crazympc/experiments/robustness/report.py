"""The robustness sweep's table (``summary.csv``), box plots and report, from ``trials.jsonl`` only.

The summary's columns and its Table R live in :mod:`crazympc.experiments.reporting`, where the study's
report reads them too.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from crazympc.experiments.reporting import (
    BOXPLOTS_PNG,
    SUMMARY_COLUMNS,
    csv_text,
    png_data,
    read_csv,
    summary_table,
    sweep_meta,
)
from crazympc.experiments.robustness.trials import CONTROLLERS, read_trials
from crazympc.records import write_atomic

COLOURS = {"nmpc-dms": "#1f77b4", "nmpc-dc": "#d62728", "report-dms": "#9ecae1", "report-dc": "#fcae91"}


def summarise(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per controller (in :data:`CONTROLLERS` order)."""
    rows = []
    names = [n for n in CONTROLLERS if any(t["spec"]["controller"] == n for t in trials)]
    for name in names:
        ts = [t for t in trials if t["spec"]["controller"] == name]
        ok = [t for t in ts if not t.get("error")]
        rmse = np.array([t["rmse_m"] for t in ok], dtype=float)
        reach = np.array([t["time_to_reach_s"] for t in ok if t.get("time_to_reach_s") is not None], dtype=float)
        steps = np.concatenate([np.asarray(t.get("step_ms", []), dtype=float) for t in ok] or [np.zeros(0)])
        n_succ = sum(bool(t.get("success")) for t in ts)
        rows.append(
            {
                "controller": name,
                "trials": len(ts),
                "successes": n_succ,
                "success_rate": n_succ / len(ts),
                "left_box": sum(bool(t.get("left_box")) for t in ok),
                "errors": len(ts) - len(ok),
                "trials_with_failed_solves": sum(t.get("failures", 0) > 0 for t in ok),
                "failed_solves": int(sum(t.get("failures", 0) for t in ok)),
                "rmse_median_m": float(np.median(rmse)) if len(rmse) else None,
                "rmse_p95_m": float(np.percentile(rmse, 95)) if len(rmse) else None,
                "time_to_reach_median_s": float(np.median(reach)) if len(reach) else None,
                "step_ms_median": float(np.median(steps)) if len(steps) else None,
                "step_ms_p95": float(np.percentile(steps, 95)) if len(steps) else None,
            }
        )
    return rows


def _boxplots(trials: list[dict[str, Any]], out: Path) -> Path | None:
    names = [n for n in CONTROLLERS if any(t["spec"]["controller"] == n for t in trials)]
    if not names:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for ax, key, ylabel, log in (
        (axes[0], "rmse_m", "position RMSE over the flight, m", False),
        (axes[1], "step_ms", "step time, ms", True),
    ):
        data = []
        for n in names:
            vals = []
            for t in trials:
                if t["spec"]["controller"] == n and not t.get("error"):
                    v = t.get(key)
                    vals.extend(v if isinstance(v, list) else [v])
            data.append(np.asarray([v for v in vals if v is not None], dtype=float))
        keep = [i for i, d in enumerate(data) if len(d)]
        if not keep:
            continue
        bp = ax.boxplot([data[i] for i in keep], patch_artist=True, whis=(5, 95), showfliers=key == "rmse_m")
        ax.set_xticks(range(1, len(keep) + 1), [names[i] for i in keep], fontsize=8)
        for patch, i in zip(bp["boxes"], keep, strict=True):
            patch.set_facecolor(COLOURS.get(names[i], "#bbbbbb"))
            patch.set_alpha(0.6)
        ax.set_ylabel(ylabel)
        if log:
            ax.set_yscale("log")
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[0].set_title("tracking quality (box: quartiles, whiskers 5-95 %)")
    axes[1].set_title("computation per control step")
    fig.suptitle("Fig. R: Monte-Carlo robustness on randomised plants")
    fig.tight_layout()
    path = out / BOXPLOTS_PNG
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def write_robustness_report(out: Path) -> dict[str, Path]:
    """``summary.csv``, ``robustness_boxplots.png``, ``robustness.md`` and ``.html`` in ``out``."""
    trials = read_trials(out)
    rows = summarise(trials)
    write_atomic(out / "summary.csv", csv_text(SUMMARY_COLUMNS, rows))
    meta = sweep_meta(out)
    table = summary_table(read_csv(out / "summary.csv"), meta)
    fig = _boxplots(trials, out)
    md = ["# crazympc robustness", "", table.markdown(), ""]
    if fig:
        md += [f"![robustness]({fig.name})", ""]
    write_atomic(out / "robustness.md", "\n".join(md) + "\n")
    body = [table.html()]
    if fig:
        data = png_data(fig)
        body.append(f"<figure><img alt='robustness' src='data:image/png;base64,{data}'></figure>")
    write_atomic(
        out / "robustness.html",
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>crazympc robustness</title></head><body>"
        f"<h1>crazympc robustness</h1>{''.join(body)}<p>{html.escape(str(meta.get('provenance', '')))}</p>"
        "</body></html>\n",
    )
    paths = {"summary": out / "summary.csv", "md": out / "robustness.md", "html": out / "robustness.html"}
    if fig:
        paths["figure"] = fig
    return paths
