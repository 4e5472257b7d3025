"""The study's report: HTML (figures embedded) and Markdown, made from the study's CSV files only.

The conclusions are computed from the data (:mod:`crazympc.experiments.study.conclusions`). A
robustness sweep written into the study folder (``DIR/robustness``) joins the report through its
files alone (:func:`crazympc.experiments.reporting.read_robustness`).
"""

from __future__ import annotations

import html
import json
from pathlib import Path

from crazympc.config import load_config
from crazympc.experiments.reporting import ReportTable, png_data, read_csv, read_robustness, write_table_csv
from crazympc.experiments.study import figures as figs
from crazympc.experiments.study.authors import authors_table, claims_table
from crazympc.experiments.study.conclusions import conclude
from crazympc.experiments.study.plan import StudyPlan
from crazympc.experiments.study.tables import (
    closed_loop_table,
    open_loop_table,
    speedup_table,
    table_ii,
    write_csvs,
)
from crazympc.records import write_atomic

CAPTIONS = {
    "fig3": "Solve time of the first set-point NLP (from rest at (0, 0, 0) to (-0.5, 0.5, 0.5), the "
    "paper configuration's weights and hard bounds) against the horizon length N, for both methods and "
    "every backend, at the report's two time steps. Each point is the median wall time of the repeats "
    "from a cold guess (rti: of one warm real-time iteration); bars show min-max.",
    "fig4": "Position deviation from the reference along the open-loop IPOPT solution for each horizon "
    "length (the report's Fig. 4). A horizon of N h seconds can only get as close as the rate and "
    "input bounds allow in that time.",
    "fig5": "Solve time against the time step h at N = 20, both methods, every backend (median, min-max).",
    "fig6": "Closed-loop set-point navigation from (0, 0, 0) to (-0.5, 0.5, 0.5) against the 1 ms RK4 "
    "plant: the report's configuration (left) and the fair one (right: both methods at N = 20, h = 0.05 s, "
    "same weights). Solid: IPOPT; dotted: the real-time iteration backend.",
    "fig7": "Position deviation from the reference per controller step (top, the report's Fig. 7) and per "
    "second (bottom: the paper configuration's methods run at different h, so steps are not comparable "
    "times).",
    "fig8": "The motor speeds applied by the IPOPT controller (the report's Fig. 8a/b).",
    "fig9": "The roll / pitch / yaw-rate / thrust setpoints the flight path would send for each plan "
    "(the corrected Algorithm 2: attitude 0.2 s ahead on the plan, mean planned thrust over 0.1 s, the "
    "firmware >= 2025.09 thrust map), the report's Fig. 9.",
    "fig10": "Hover: holding (0, 0, 0.5) from rest there, and from a perturbed start (0.1 m off, tilted and "
    "turned), both configurations, IPOPT.",
    "fig11": "Distribution of the per-step time (wall time until the input is known plus the real-time "
    "iteration's preparation) of every backend on the closed-loop set-point task.",
}


def write_report(out: Path, plan: StudyPlan) -> dict[str, Path]:
    """Write the CSVs, figures and the report of the study in ``out``; returns the paths."""
    paths = write_csvs(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    ol, dev, cl = paths["open_loop"], paths["open_loop_deviation"], paths["closed_loop"]
    backends = plan.backends
    made = {
        "fig3": figs.fig_solve_time_vs_N(ol, fig_dir, plan.h_for_N, backends),
        "fig4": figs.fig_open_loop_deviation(dev, fig_dir, plan.h_for_N),
        "fig5": figs.fig_solve_time_vs_h(ol, fig_dir, plan.N_for_h, backends),
        "fig6": figs.fig_trajectory_3d(out, cl, fig_dir, plan.presets),
        "fig7": figs.fig_deviation(out, cl, fig_dir, plan.presets),
        "fig8": figs.fig_motor_speeds(out, cl, fig_dir, plan.presets),
        "fig9": figs.fig_setpoints(out, cl, fig_dir, plan.presets),
        "fig10": figs.fig_hover(out, cl, fig_dir, plan.presets, plan.tasks),
        "fig11": figs.fig_step_times(out, cl, fig_dir, plan.presets, backends),
    }
    ol_rows, cl_rows, sp_rows = read_csv(ol), read_csv(cl), read_csv(paths["speedups"])
    paper_h = {m: load_config(m, "setpoint", "paper").transcription.h for m in ("dms", "dc")}
    tables = [
        table_ii(ol_rows, paper_h, plan.N_for_h),
        speedup_table(sp_rows),
        closed_loop_table(cl_rows),
        open_loop_table(ol_rows),
        authors_table(cl_rows),
        claims_table(cl_rows),
    ]
    for t in tables:
        write_table_csv(t, out / "data" / f"table_{t.title.split()[-1].lower()}.csv")
    conclusions = conclude(ol_rows, cl_rows, plan, sp_rows)
    study = json.loads((out / "study.json").read_text(encoding="utf-8"))
    errors = [r for r in ol_rows + cl_rows if r.get("error")]
    md = _markdown(study, plan, made, tables, conclusions, errors, out)
    write_atomic(out / "report.md", md)
    write_atomic(out / "report.html", _html(study, plan, made, tables, conclusions, errors, out))
    files = {**paths, "report_md": out / "report.md", "report_html": out / "report.html"}
    files.update({k: v for k, v in made.items() if v is not None})
    return files


# ---- rendering -------------------------------------------------------------------------------------


def _header_lines(study: dict, plan: StudyPlan) -> list[str]:
    prov = study.get("provenance", {})
    v = prov.get("versions", {})
    return [
        f"Machine: {prov.get('cpu')} ({prov.get('cores')} cores), {prov.get('platform')}; Python "
        f"{prov.get('python')}, CasADi {v.get('casadi')}, numpy {v.get('numpy')}, crazympc {v.get('crazympc')}.",
        f"Started {study.get('started')}; the {plan.name} grid: N in "
        f"{list(plan.N_grid)} at h in {list(plan.h_for_N)} s, h in {list(plan.h_grid)} s at N = {plan.N_for_h}, "
        f"{plan.repeats} repeats per open-loop point, backends {list(plan.backends)}, closed-loop presets "
        f"{list(plan.presets)} on tasks {list(plan.tasks)}, {plan.speedup_repeats} interleaved runs of "
        f"{plan.speedup_steps} steps per speed-up"
        + (f", the authors' configuration with {list(plan.authors_backends)}." if plan.authors_backends else "."),
        "Every number below comes from the CSV files in data/ (open_loop.csv, open_loop_deviation.csv, "
        "closed_loop.csv and the per-run trajectories in data/closed_loop/); each experiment's full "
        "configuration and its hash are in data/units/.",
    ]


def _fig_order():
    return [
        ("Open loop (the report's Section VI-A)", ["fig3", "fig4", "fig5"]),
        ("Closed loop (the report's Section VI-B)", ["fig6", "fig7", "fig8", "fig9", "fig10", "fig11"]),
    ]


def _robustness(out: Path) -> tuple[ReportTable, Path | None] | None:
    """Table R and its box plots when ``out/robustness`` holds a sweep (``crazympc robustness``)."""
    return read_robustness(out / "robustness")


def _robustness_markdown(out: Path) -> list[str]:
    got = _robustness(out)
    if got is None:
        return []
    table, fig = got
    lines = ["## Robustness (crazympc robustness)", "", table.markdown(), ""]
    if fig is not None:
        lines += [f"![robustness](robustness/{fig.name})", ""]
    return lines


def _markdown(study, plan, made, tables, conclusions, errors, out: Path) -> str:
    t2, tc, tb, ta, td, te = tables
    lines = ["# crazympc study: direct multiple shooting vs direct collocation for the Crazyflie 2.1", ""]
    lines += [*_header_lines(study, plan), "", "## Conclusions (computed from the data)", ""]
    lines += [f"- {c}" for c in conclusions] + [""]
    for title, keys in _fig_order():
        lines += [f"## {title}", ""]
        if title.startswith("Open"):
            lines += [t2.markdown(), ""]
        else:
            lines += [tc.markdown(), "", tb.markdown(), ""]
            if td.rows:
                lines += [td.markdown(), ""]
            lines += [te.markdown(), ""]
        for k in keys:
            if made.get(k):
                lines += [f"![{k}](figures/{made[k].name})", "", f"*{CAPTIONS[k]}*", ""]
    lines += _robustness_markdown(out)
    lines += ["## Open-loop data", "", ta.markdown(), ""]
    if errors:
        lines += ["## Experiments that failed", ""]
        lines += [
            f"- {r.get('method')} {r.get('backend')} {r.get('preset', '')} {r.get('task', '')}: {r['error']}"
            for r in errors
        ]
    return "\n".join(lines) + "\n"


_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:1em 0;font-size:13px}td,th{border:1px solid #ccc;padding:3px 7px;"
    "text-align:right}th{background:#f2f2f2}caption{text-align:left;padding:4px 0;font-size:13px}"
    "figure{margin:1.5em 0}figcaption{font-size:13px;color:#444}img{max-width:100%}"
)


def _html(study, plan, made, tables: list[ReportTable], conclusions, errors, out: Path) -> str:
    t2, tc, tb, ta, td, te = tables
    h = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>crazympc study</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>crazympc study: direct multiple shooting vs direct collocation for the Crazyflie 2.1</h1>",
    ]
    h += [f"<p>{html.escape(line)}</p>" for line in _header_lines(study, plan)]
    h += ["<h2>Conclusions (computed from the data)</h2><ul>"]
    h += [f"<li>{html.escape(c)}</li>" for c in conclusions] + ["</ul>"]
    for title, keys in _fig_order():
        h.append(f"<h2>{html.escape(title)}</h2>")
        h += (
            [t2.html()]
            if title.startswith("Open")
            else [tc.html(), tb.html(), *([td.html()] if td.rows else []), te.html()]
        )
        for k in keys:
            p = made.get(k)
            if p:
                data = png_data(p)
                h.append(
                    f"<figure><img alt='{k}' src='data:image/png;base64,{data}'>"
                    f"<figcaption>{html.escape(CAPTIONS[k])}</figcaption></figure>"
                )
    got = _robustness(out)
    if got is not None:
        table, fig = got
        h += ["<h2>Robustness (crazympc robustness)</h2>", table.html()]
        if fig is not None:
            data = png_data(fig)
            h.append(f"<figure><img alt='robustness' src='data:image/png;base64,{data}'></figure>")
    h += ["<h2>Open-loop data</h2>", ta.html()]
    if errors:
        h.append("<h2>Experiments that failed</h2><ul>")
        h += [
            "<li>" + html.escape(f"{r.get('method')} {r.get('backend')} {r.get('preset', '')}: {r['error']}") + "</li>"
            for r in errors
        ]
        h.append("</ul>")
    h.append("</body></html>")
    return "\n".join(h) + "\n"
