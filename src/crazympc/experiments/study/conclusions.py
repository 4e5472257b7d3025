"""The study's conclusions, each sentence computed from the rows of its CSV files.

Which method converged in fewer steps, which solved faster and by what ratio, under which settings,
whether the report's "collocation is faster" survives the fair comparison, and what the fast
backends gain over the report's method.
"""

from __future__ import annotations

import numpy as np

from crazympc.experiments.reporting import num
from crazympc.experiments.study.authors import claim_sentences, claims_table
from crazympc.experiments.study.plan import REPORT_CLOSED_LOOP, StudyPlan
from crazympc.experiments.study.tables import speedup_summary

Rows = list[dict[str, str]]


def conclude(ol_rows: Rows, cl_rows: Rows, plan: StudyPlan, speedups: Rows | None = None) -> list[str]:
    """The conclusions of the study, each sentence computed from the CSV rows (``speedups``: the rows
    of ``data/speedups.csv``, the interleaved runs)."""
    out: list[str] = []
    for preset in plan.presets:
        out += _setpoint(cl_rows, preset, plan.backends)
    out += _report_claim(cl_rows, plan.backends)
    out += _report_step_counts(cl_rows)
    out += claim_sentences(claims_table(cl_rows))
    out += _open_loop(ol_rows, plan)
    for preset in plan.presets:
        out += _real_time_iteration(cl_rows, speedups or [], preset)
    return out


def _find(rows: Rows, **kw) -> dict[str, str] | None:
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


def _setpoint_pair(cl_rows: Rows, preset: str, backend: str) -> tuple[dict[str, str] | None, dict[str, str] | None]:
    """The DMS and DC set-point runs of ``preset`` with ``backend``."""
    return (
        _find(cl_rows, preset=preset, task="setpoint", method="dms", backend=backend),
        _find(cl_rows, preset=preset, task="setpoint", method="dc", backend=backend),
    )


def _steps_sentence(dms: dict[str, str], dc: dict[str, str]) -> str:
    """Which method reached 0.05 m, and in how many steps (and seconds)."""
    sd, sc = _steps(dms), _steps(dc)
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
    return steps


def _setpoint(cl_rows: Rows, preset: str, backends: tuple[str, ...]) -> list[str]:
    """The set-point task of one preset: steps to converge (IPOPT), then the step time of every backend."""
    dms, dc = _setpoint_pair(cl_rows, preset, "ipopt")
    if not (dms and dc):
        return []
    grids = f"DMS {dms['grid']}, DC {dc['grid']}"
    out = [f"Set-point task, {preset} configuration ({grids}), IPOPT: {_steps_sentence(dms, dc)}."]
    for backend in backends:
        a, b = _setpoint_pair(cl_rows, preset, backend)
        if a and b and num(a["step_ms_median"]) and num(b["step_ms_median"]):
            out.append(
                f"Median step time, {preset}, {backend}: "
                + _ratio_text(
                    "multiple shooting", float(a["step_ms_median"]), "collocation", float(b["step_ms_median"])
                )
                + "."
            )
    return out


def _report_claim(cl_rows: Rows, backends: tuple[str, ...]) -> list[str]:
    """Whether the report's "collocation is faster" survives the fair comparison, backend by backend."""
    rep_ratio = REPORT_CLOSED_LOOP["dms"]["mean_ms"] / REPORT_CLOSED_LOOP["dc"]["mean_ms"]
    held, failed = [], []
    for backend in backends:
        a, b = _setpoint_pair(cl_rows, "fair", backend)
        # Medians: a mean is dominated by the cold first step (for sqp and rti it includes building
        # the IPOPT instance of the cold start), which says nothing about the method.
        if a and b and num(a["step_ms_median"]) and num(b["step_ms_median"]):
            ratio = float(a["step_ms_median"]) / float(b["step_ms_median"])
            (held if ratio > 1 else failed).append(f"{backend} (DMS/DC median step time {ratio:.2f})")
    if not (held or failed):
        return []
    verdict = "does not survive" if not held else "survives only partly" if failed else "survives"
    return [
        f"The report's finding that collocation is faster ({REPORT_CLOSED_LOOP['dc']['mean_ms']} ms against "
        f"{REPORT_CLOSED_LOOP['dms']['mean_ms']} ms average, {rep_ratio:.1f}x, with DMS at h = 0.01 s and DC at "
        f"h = 0.05 s) {verdict} the fair comparison (same N = 20, h = 0.05 s, weights, bounds, tolerance): "
        + (f"collocation is faster under {', '.join(held)}" if held else "")
        + ("; " if held and failed else "")
        + (f"multiple shooting is faster under {', '.join(failed)}" if failed else "")
        + "."
    ]


def _report_step_counts(cl_rows: Rows) -> list[str]:
    """The report's steps to converge against this study's paper configuration (IPOPT)."""
    pd, pc = _setpoint_pair(cl_rows, "paper", "ipopt")
    if not (pd and pc):
        return []
    return [
        f"The report's step counts (84 DMS, 15 DC) against this study's paper configuration: "
        f"DMS {'never' if _steps(pd) is None else f'{_steps(pd):.0f}'}, DC "
        f"{'never' if _steps(pc) is None else f'{_steps(pc):.0f}'} steps to 0.05 m."
    ]


def _open_loop(ol_rows: Rows, plan: StudyPlan) -> list[str]:
    """The open-loop solve times and end-of-horizon deviations of both methods (IPOPT, N = N_for_h)."""
    out = []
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
    return out


def _real_time_iteration(cl_rows: Rows, speedups: Rows, preset: str) -> list[str]:
    """The real-time iteration against the report's method, from the interleaved runs, per method: the
    CPU-time ratio (which load does not inflate), the wall-time one beside it."""
    out = []
    for method in ("dms", "dc"):
        ratios = speedup_summary(speedups, preset, method, "rti")
        wall = speedup_summary(speedups, preset, method, "rti", "ratio")
        rti = _find(cl_rows, preset=preset, task="setpoint", method=method, backend="rti")
        ipo = _find(cl_rows, preset=preset, task="setpoint", method=method, backend="ipopt")
        if ratios:
            spread = f"{min(ratios):.0f}-{max(ratios):.0f}x over {len(ratios)} interleaved runs"
            out.append(
                f"Real-time iteration, {preset} {method.upper()}: {np.median(ratios):.0f}x less CPU time per step "
                f"than the report's method at the same states ({spread}; in wall time {min(wall):.0f}-"
                f"{max(wall):.0f}x); steps to 0.05 m {_steps_text(rti)} against IPOPT's {_steps_text(ipo)}."
            )
    return out
