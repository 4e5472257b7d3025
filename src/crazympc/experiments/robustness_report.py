"""The robustness sweep's table (``summary.csv``), box plots and report, from ``trials.jsonl`` only."""

from __future__ import annotations

import base64
import csv
import html
import io
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from crazympc.experiments.robustness import CONTROLLERS, read_trials
from crazympc.experiments.study_tables import ReportTable, read_csv
from crazympc.records import write_atomic

SUMMARY_COLUMNS = (
    "controller",
    "trials",
    "successes",
    "success_rate",
    "left_box",
    "errors",
    "trials_with_failed_solves",
    "failed_solves",
    "rmse_median_m",
    "rmse_p95_m",
    "time_to_reach_median_s",
    "step_ms_median",
    "step_ms_p95",
)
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


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def summary_table(rows: list[dict[str, str]], meta: dict[str, Any]) -> ReportTable:
    n = meta.get("trials", "?")
    t = ReportTable(
        "Table R",
        f"Monte-Carlo robustness, {n} randomised plants per controller (mass +-15 %, inertia +-20 %, thrust "
        "coefficient +-10 %, motor lag 0.1 s, latency 10 ms, drag, gusts up to about 0.5 m/s), set-point "
        "task reached within 0.05 m and held 1 s. Success: reached, held, never left the box, nothing raised. "
        "Failed solves are never applied (counted). Step time: per control step, median and p95 over all "
        "steps (the PID baseline: one 2 ms firmware tick).",
        [
            "controller",
            "success",
            "rate",
            "left box",
            "errors",
            "trials with failed solves",
            "RMSE median m",
            "RMSE p95 m",
            "reach median s",
            "step ms median",
            "step ms p95",
        ],
    )
    for r in rows:

        def f(key: str, spec: str = ".3f", r: dict[str, str] = r) -> str:
            return "-" if r[key] == "" else format(float(r[key]), spec)

        t.rows.append(
            [
                r["controller"],
                f"{r['successes']}/{r['trials']}",
                f"{100 * float(r['success_rate']):.1f} %",
                r["left_box"],
                r["errors"],
                r["trials_with_failed_solves"],
                f("rmse_median_m"),
                f("rmse_p95_m"),
                f("time_to_reach_median_s", ".2f"),
                f("step_ms_median", ".2f"),
                f("step_ms_p95", ".2f"),
            ]
        )
    return t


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
    path = out / "robustness_boxplots.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def write_robustness_report(out: Path) -> dict[str, Path]:
    """``summary.csv``, ``robustness_boxplots.png``, ``robustness.md`` and ``.html`` in ``out``."""
    trials = read_trials(out)
    rows = summarise(trials)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS))
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k)) for k in SUMMARY_COLUMNS})
    write_atomic(out / "summary.csv", buf.getvalue())
    meta = json.loads((out / "sweep.json").read_text(encoding="utf-8")) if (out / "sweep.json").is_file() else {}
    table = summary_table(read_csv(out / "summary.csv"), meta)
    fig = _boxplots(trials, out)
    md = ["# crazympc robustness", "", table.markdown(), ""]
    if fig:
        md += [f"![robustness]({fig.name})", ""]
    write_atomic(out / "robustness.md", "\n".join(md) + "\n")
    body = [table.html()]
    if fig:
        data = base64.b64encode(fig.read_bytes()).decode()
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
