"""The study's report: HTML (figures embedded) and Markdown, made from the study's CSV files only.

The conclusions are computed from the data: which method converged in fewer steps, which solved
faster and by what ratio, under which settings, and whether the report's "collocation is faster"
survives the fair comparison.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from crazympc.config import load_config
from crazympc.experiments import study_figures as figs
from crazympc.experiments.study import REPORT_CLOSED_LOOP, StudyPlan
from crazympc.experiments.study_tables import (
    ReportTable,
    closed_loop_table,
    num,
    open_loop_table,
    read_csv,
    speedup_table,
    table_ii,
    write_csvs,
    write_table_csv,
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
    ol_rows, cl_rows = read_csv(ol), read_csv(cl)
    paper_h = {m: load_config(m, "setpoint", "paper").transcription.h for m in ("dms", "dc")}
    tables = [
        table_ii(ol_rows, paper_h, plan.N_for_h),
        speedup_table(cl_rows),
        closed_loop_table(cl_rows),
        open_loop_table(ol_rows),
    ]
    for t in tables:
        write_table_csv(t, out / "data" / f"table_{t.title.split()[-1].lower()}.csv")
    conclusions = conclude(ol_rows, cl_rows, plan)
    study = json.loads((out / "study.json").read_text(encoding="utf-8"))
    errors = [r for r in ol_rows + cl_rows if r.get("error")]
    md = _markdown(study, plan, made, tables, conclusions, errors, out)
    write_atomic(out / "report.md", md)
    write_atomic(out / "report.html", _html(study, plan, made, tables, conclusions, errors, out))
    files = {**paths, "report_md": out / "report.md", "report_html": out / "report.html"}
    files.update({k: v for k, v in made.items() if v is not None})
    return files


# ---- conclusions -----------------------------------------------------------------------------------


def _find(rows, **kw) -> dict[str, str] | None:
    for r in rows:
        if all(r.get(k) == v for k, v in kw.items()) and not r.get("error"):
            return r
    return None


def _steps(r) -> float | None:
    return num(r["steps_to_converge"]) if r else None


def _steps_text(r) -> str:
    s = _steps(r)
    return "never" if s is None else f"{s:.0f}"


def _ratio_text(a_name: str, a: float, b_name: str, b: float) -> str:
    if a <= b:
        return f"{a_name} is faster: {a:.2f} ms against {b:.2f} ms ({b / a:.1f}x)"
    return f"{b_name} is faster: {b:.2f} ms against {a:.2f} ms ({a / b:.1f}x)"


def conclude(ol_rows: list[dict[str, str]], cl_rows: list[dict[str, str]], plan: StudyPlan) -> list[str]:
    """The conclusions of the study, each sentence computed from the CSV rows."""
    out: list[str] = []
    for preset in plan.presets:
        dms = _find(cl_rows, preset=preset, task="setpoint", method="dms", backend="ipopt")
        dc = _find(cl_rows, preset=preset, task="setpoint", method="dc", backend="ipopt")
        if not (dms and dc):
            continue
        sd, sc = _steps(dms), _steps(dc)
        grids = f"DMS {dms['grid']}, DC {dc['grid']}"
        if sd is None and sc is None:
            steps = "neither method reached 0.05 m"
        elif sd is None:
            steps = (
                f"only collocation reached 0.05 m ({sc:.0f} steps = {float(dc['time_to_converge_s']):.2f} s); "
                f"multiple shooting never did ({dms['stopped']}, {dms['failures']} failed solves)"
            )
        elif sc is None:
            steps = f"only multiple shooting reached 0.05 m ({sd:.0f} steps); collocation never did ({dc['stopped']})"
        elif sd == sc:
            steps = f"both reached 0.05 m in {sd:.0f} steps"
        else:
            fewer = "collocation" if sc < sd else "multiple shooting"
            steps = f"{fewer} converged in fewer steps ({sc:.0f} DC against {sd:.0f} DMS)"
        td, tc = num(dms["time_to_converge_s"]), num(dc["time_to_converge_s"])
        if td is not None and tc is not None and sd != sc:
            steps += f"; in time, {td:.2f} s DMS against {tc:.2f} s DC"
        out.append(f"Set-point task, {preset} configuration ({grids}), IPOPT: {steps}.")
        for backend in plan.backends:
            a = _find(cl_rows, preset=preset, task="setpoint", method="dms", backend=backend)
            b = _find(cl_rows, preset=preset, task="setpoint", method="dc", backend=backend)
            if a and b and num(a["step_ms_median"]) and num(b["step_ms_median"]):
                out.append(
                    f"Median step time, {preset}, {backend}: "
                    + _ratio_text(
                        "multiple shooting", float(a["step_ms_median"]), "collocation", float(b["step_ms_median"])
                    )
                    + "."
                )
    # the report's claim
    rep_ratio = REPORT_CLOSED_LOOP["dms"]["mean_ms"] / REPORT_CLOSED_LOOP["dc"]["mean_ms"]
    held, failed = [], []
    for backend in plan.backends:
        a = _find(cl_rows, preset="fair", task="setpoint", method="dms", backend=backend)
        b = _find(cl_rows, preset="fair", task="setpoint", method="dc", backend=backend)
        # Medians: a mean is dominated by the cold first step (for sqp and rti it includes building
        # the IPOPT instance of the cold start), which says nothing about the method.
        if a and b and num(a["step_ms_median"]) and num(b["step_ms_median"]):
            ratio = float(a["step_ms_median"]) / float(b["step_ms_median"])
            (held if ratio > 1 else failed).append(f"{backend} (DMS/DC median step time {ratio:.2f})")
    if held or failed:
        verdict = "does not survive" if not held else "survives only partly" if failed else "survives"
        out.append(
            f"The report's finding that collocation is faster ({REPORT_CLOSED_LOOP['dc']['mean_ms']} ms against "
            f"{REPORT_CLOSED_LOOP['dms']['mean_ms']} ms average, {rep_ratio:.1f}x, with DMS at h = 0.01 s and DC at "
            f"h = 0.05 s) {verdict} the fair comparison (same N = 20, h = 0.05 s, weights, bounds, tolerance): "
            + (f"collocation is faster under {', '.join(held)}" if held else "")
            + ("; " if held and failed else "")
            + (f"multiple shooting is faster under {', '.join(failed)}" if failed else "")
            + "."
        )
    pd = _find(cl_rows, preset="paper", task="setpoint", method="dms", backend="ipopt")
    pc = _find(cl_rows, preset="paper", task="setpoint", method="dc", backend="ipopt")
    if pd and pc:
        out.append(
            f"The report's step counts (84 DMS, 15 DC) against this study's paper configuration: "
            f"DMS {'never' if _steps(pd) is None else f'{_steps(pd):.0f}'}, DC "
            f"{'never' if _steps(pc) is None else f'{_steps(pc):.0f}'} steps to 0.05 m."
        )
    # open loop
    N = plan.N_for_h
    for h in plan.h_for_N:
        a = _find(ol_rows, method="dms", backend="ipopt", N=str(N), h_s=f"{h:g}")
        b = _find(ol_rows, method="dc", backend="ipopt", N=str(N), h_s=f"{h:g}")
        if a and b and num(a["median_ms"]) and num(b["median_ms"]):
            fa, fb = num(a["final_deviation_m"]), num(b["final_deviation_m"])
            dev = ""
            if fa is not None and fb is not None:
                closer = "collocation" if fb < fa else "multiple shooting"
                dev = f"; end-of-horizon deviation {fa:.3f} m DMS, {fb:.3f} m DC ({closer} ends closer)"
            out.append(
                f"Open loop, N = {N}, h = {h:g} s, IPOPT: "
                + _ratio_text("multiple shooting", float(a["median_ms"]), "collocation", float(b["median_ms"]))
                + dev
                + "."
            )
    # the fast backends against the report's method
    for preset in plan.presets:
        for method in ("dms", "dc"):
            base = _find(cl_rows, preset=preset, task="setpoint", method=method, backend="baseline")
            rti = _find(cl_rows, preset=preset, task="setpoint", method=method, backend="rti")
            ipo = _find(cl_rows, preset=preset, task="setpoint", method=method, backend="ipopt")
            if base and rti and num(base["step_ms_median"]) and num(rti["step_ms_median"]):
                b, r = float(base["step_ms_median"]), float(rti["step_ms_median"])
                out.append(
                    f"Real-time iteration, {preset} {method.upper()}: median step {r:.2f} ms against "
                    f"{b:.1f} ms for the report's method in the same run ({b / r:.0f}x); steps to 0.05 m "
                    f"{_steps_text(rti)} against IPOPT's {_steps_text(ipo)}."
                )
    return out


# ---- rendering -------------------------------------------------------------------------------------


def _header_lines(study: dict, plan: StudyPlan) -> list[str]:
    prov = study.get("provenance", {})
    v = prov.get("versions", {})
    return [
        f"Machine: {prov.get('cpu')} ({prov.get('cores')} cores), {prov.get('platform')}; Python "
        f"{prov.get('python')}, CasADi {v.get('casadi')}, numpy {v.get('numpy')}, crazympc {v.get('crazympc')}.",
        f"Started {study.get('started')}; {'quick (reduced) grid' if plan.quick else 'full grid'}: N in "
        f"{list(plan.N_grid)} at h in {list(plan.h_for_N)} s, h in {list(plan.h_grid)} s at N = {plan.N_for_h}, "
        f"{plan.repeats} repeats per open-loop point, backends {list(plan.backends)}, closed-loop presets "
        f"{list(plan.presets)} on tasks {list(plan.tasks)}.",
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
    rdir = out / "robustness"
    if not (rdir / "summary.csv").is_file():
        return None
    from crazympc.experiments.robustness_report import summary_table

    meta = json.loads((rdir / "sweep.json").read_text(encoding="utf-8")) if (rdir / "sweep.json").is_file() else {}
    fig = rdir / "robustness_boxplots.png"
    return summary_table(read_csv(rdir / "summary.csv"), meta), fig if fig.is_file() else None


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
    t2, tc, tb, ta = tables
    lines = ["# crazympc study: direct multiple shooting vs direct collocation for the Crazyflie 2.1", ""]
    lines += [*_header_lines(study, plan), "", "## Conclusions (computed from the data)", ""]
    lines += [f"- {c}" for c in conclusions] + [""]
    for title, keys in _fig_order():
        lines += [f"## {title}", ""]
        if title.startswith("Open"):
            lines += [t2.markdown(), ""]
        else:
            lines += [tc.markdown(), "", tb.markdown(), ""]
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
    t2, tc, tb, ta = tables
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
        h += [t2.html()] if title.startswith("Open") else [tc.html(), tb.html()]
        for k in keys:
            p = made.get(k)
            if p:
                data = base64.b64encode(p.read_bytes()).decode()
                h.append(
                    f"<figure><img alt='{k}' src='data:image/png;base64,{data}'>"
                    f"<figcaption>{html.escape(CAPTIONS[k])}</figcaption></figure>"
                )
    got = _robustness(out)
    if got is not None:
        table, fig = got
        h += ["<h2>Robustness (crazympc robustness)</h2>", table.html()]
        if fig is not None:
            data = base64.b64encode(fig.read_bytes()).decode()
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
