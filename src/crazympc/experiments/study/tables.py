"""The study's raw-data tables (CSV) and the report tables made from them.

``collect`` reads the experiment records of a study folder; ``write_csvs`` flattens them into
``data/open_loop.csv``, ``data/open_loop_deviation.csv`` and ``data/closed_loop.csv``. Every
table, figure and conclusion of the report is computed from those CSV files (and the per-run
trajectory CSVs) only, so a reader can regenerate any number from the raw data.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from crazympc.experiments.reporting import ReportTable, csv_text, num
from crazympc.experiments.study.plan import AUTHORS_TABLE_II, REPORT_CLOSED_LOOP, REPORT_TABLE_II, units_dir
from crazympc.records import write_atomic

OPEN_LOOP_COLUMNS = (
    "method",
    "N",
    "h_s",
    "backend",
    "solve_kind",
    "repeats",
    "successes",
    "median_ms",
    "p25_ms",
    "p75_ms",
    "min_ms",
    "max_ms",
    "solver_median_ms",
    "iterations_median",
    "final_deviation_m",
    "min_deviation_m",
    "build_s",
    "status",
    "error",
    "config_hash",
)
DEVIATION_COLUMNS = ("method", "N", "h_s", "backend", "node", "t_s", "deviation_m")
CLOSED_LOOP_COLUMNS = (
    "preset",
    "task",
    "method",
    "backend",
    "grid",
    "steps",
    "steps_to_converge",
    "time_to_converge_s",
    "step_ms_mean",
    "step_ms_median",
    "step_ms_p95",
    "step_ms_max",
    "solver_ms_median",
    "iterations_median",
    "failures",
    "inside_box",
    "held",
    "final_deviation_m",
    "max_violation_applied",
    "stopped",
    "build_s",
    "plant_kind",
    "stop_rule",
    "solves_to_0.05m",
    "solves_to_0.01m",
    "converged_in_steps",
    "authors_average_ms",
    "trajectory",
    "setpoints",
    "error",
    "config_hash",
)
#: Columns of ``data/speedups.csv``: one row per interleaved run and backend.
SPEEDUP_COLUMNS = (
    "preset",
    "method",
    "grid",
    "reference",
    "backend",
    "run",
    "steps",
    "failures",
    "reference_median_ms",
    "median_ms",
    "ratio",
    "pair_ratio_median",
    "reference_cpu_median_ms",
    "cpu_median_ms",
    "cpu_ratio",
    "hpipm_build",
    "config_hash",
)


def collect(out: Path) -> list[dict[str, Any]]:
    """Every experiment record in a study folder, sorted by id (unreadable files are skipped)."""
    records = []
    for path in sorted(units_dir(out).glob("*.json")):
        try:
            records.append(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError):
            continue
    return records


def open_loop_rows(records: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    rows, dev_rows = [], []
    for rec in records:
        if rec.get("kind") != "open_loop":
            continue
        spec, res = rec["spec"], rec.get("result") or {}
        ms = np.asarray(res.get("wall_ms", []), dtype=float)
        dev = np.asarray(res.get("deviation_m", []), dtype=float)
        finite = dev[np.isfinite(dev)]
        row = {
            "method": spec["method"],
            "N": spec["N"],
            "h_s": spec["h"],
            "backend": spec["backend"],
            "solve_kind": res.get("solve_kind"),
            "repeats": spec["repeats"],
            "successes": int(sum(res.get("success", []))),
            "solver_median_ms": float(np.median(res["solver_ms"])) if res.get("solver_ms") else None,
            "iterations_median": float(np.median(res["iterations"])) if res.get("iterations") else None,
            "final_deviation_m": float(finite[-1]) if len(finite) == len(dev) and len(dev) else None,
            "min_deviation_m": float(finite.min()) if len(finite) else None,
            "build_s": res.get("build_s"),
            "status": res.get("status"),
            "error": rec.get("error"),
            "config_hash": rec.get("config_hash"),
        }
        if len(ms):
            row.update(
                {
                    "median_ms": float(np.median(ms)),
                    "p25_ms": float(np.percentile(ms, 25)),
                    "p75_ms": float(np.percentile(ms, 75)),
                    "min_ms": float(ms.min()),
                    "max_ms": float(ms.max()),
                }
            )
        rows.append(row)
        for k, (t, d) in enumerate(zip(res.get("node_t_s", []), res.get("deviation_m", []), strict=False)):
            dev_rows.append(
                {
                    "method": spec["method"],
                    "N": spec["N"],
                    "h_s": spec["h"],
                    "backend": spec["backend"],
                    "node": k,
                    "t_s": t,
                    "deviation_m": d,
                }
            )
    return rows, dev_rows


def closed_loop_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for rec in records:
        if rec.get("kind") != "closed_loop":
            continue
        spec, res = rec["spec"], rec.get("result") or {}
        s = res.get("summary", {})
        files = res.get("files", {})
        rows.append(
            {
                "preset": spec["preset"],
                "task": spec["task"],
                "method": spec["method"],
                "backend": spec["backend"],
                "grid": s.get("grid"),
                "steps": s.get("steps"),
                "steps_to_converge": s.get("steps_to_converge"),
                "time_to_converge_s": s.get("time_to_converge_s"),
                "step_ms_mean": s.get("step_ms_mean"),
                "step_ms_median": s.get("step_ms_median"),
                "step_ms_p95": s.get("step_ms_p95"),
                "step_ms_max": s.get("step_ms_max"),
                "solver_ms_median": s.get("solve_ms_median"),
                "iterations_median": s.get("iterations_median"),
                "failures": s.get("failures"),
                "inside_box": s.get("inside_box"),
                "held": s.get("held"),
                "final_deviation_m": s.get("final_deviation_m"),
                "max_violation_applied": s.get("max_violation_applied"),
                "stopped": s.get("stopped"),
                "build_s": s.get("build_time_s"),
                "plant_kind": spec.get("plant_kind"),
                "stop_rule": spec.get("stop_rule"),
                # the authors' metrics (present once the run summary has them)
                "solves_to_0.05m": s.get("solves_to_0.05m"),
                "solves_to_0.01m": s.get("solves_to_0.01m"),
                "converged_in_steps": s.get("converged_in_steps"),
                "authors_average_ms": s.get("authors_average_ms"),
                "trajectory": files.get("trajectory"),
                "setpoints": files.get("setpoints"),
                "error": rec.get("error"),
                "config_hash": rec.get("config_hash"),
            }
        )
    return rows


def _ratio_rows(record: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per interleaved run and backend: medians of the reference's and the backend's step
    times (wall and CPU, after the cold first step), their ratios, and the median of the per-step
    ratios (reference's step k over the backend's step k, at the same state)."""
    spec, res = record["spec"], record.get("result") or {}
    ref = res.get("reference", spec.get("reference", "baseline"))
    rows = []
    for i, run in enumerate(res.get("runs", [])):
        rw, rc = np.asarray(run["wall_ms"][ref][1:]), np.asarray(run["cpu_ms"][ref][1:])
        for backend in run["wall_ms"]:
            bw, bc = np.asarray(run["wall_ms"][backend][1:]), np.asarray(run["cpu_ms"][backend][1:])
            if not (len(rw) and len(bw)):
                continue
            rows.append(
                {
                    "preset": spec["preset"],
                    "method": spec["method"],
                    "grid": res.get("grid"),
                    "reference": ref,
                    "backend": backend,
                    "run": i,
                    "steps": len(bw),
                    "failures": int(len(bw) - sum(run["ok"][backend][1:])),
                    "reference_median_ms": float(np.median(rw)),
                    "median_ms": float(np.median(bw)),
                    "ratio": float(np.median(rw) / np.median(bw)),
                    "pair_ratio_median": float(np.median(rw / bw)),
                    "reference_cpu_median_ms": float(np.median(rc)),
                    "cpu_median_ms": float(np.median(bc)),
                    "cpu_ratio": float(np.median(rc) / np.median(bc)) if np.median(bc) > 0 else None,
                    "hpipm_build": (res.get("hpipm_builds") or {}).get(backend),
                    "config_hash": (res.get("config_hashes") or {}).get(backend),
                }
            )
    return rows


def speedup_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``data/speedups.csv``: every interleaved run of every speed-up experiment."""
    return [row for rec in records if rec.get("kind") == "speedup" and not rec.get("error") for row in _ratio_rows(rec)]


def write_csvs(out: Path) -> dict[str, Path]:
    """Flatten the experiment records into the study's CSVs; returns their paths."""
    records = collect(out)
    ol, dev = open_loop_rows(records)
    paths = {
        "open_loop": out / "data" / "open_loop.csv",
        "open_loop_deviation": out / "data" / "open_loop_deviation.csv",
        "closed_loop": out / "data" / "closed_loop.csv",
        "speedups": out / "data" / "speedups.csv",
    }
    write_atomic(paths["open_loop"], csv_text(OPEN_LOOP_COLUMNS, ol))
    write_atomic(paths["open_loop_deviation"], csv_text(DEVIATION_COLUMNS, dev))
    write_atomic(paths["closed_loop"], csv_text(CLOSED_LOOP_COLUMNS, closed_loop_rows(records)))
    write_atomic(paths["speedups"], csv_text(SPEEDUP_COLUMNS, speedup_rows(records)))
    return paths


# ---- report tables ---------------------------------------------------------------------------------


def _ms(v: str | None) -> str:
    x = num(v)
    if x is None:
        return "-"
    return f"{x:.2f}" if x < 10 else f"{x:.1f}"


def _int(v: str | None) -> str:
    x = num(v)
    return "-" if x is None else f"{x:.0f}"


def _m(v: str | None) -> str:
    x = num(v)
    return "-" if x is None else f"{x:.3f}"


def _yes(v: str | None) -> str:
    return {"true": "yes", "false": "no"}.get(v or "", "-")


def table_ii(open_loop: list[dict[str, str]], paper_h: dict[str, float], N: int = 20) -> ReportTable:
    """Table II, the report's chosen settings, as printed and as measured here."""
    t = ReportTable(
        "Table II",
        f"Settings of the methods. 'report' is the report's table as printed; 'this study' is the paper "
        f"configuration run here, with the smallest position deviation from the reference along the "
        f"open-loop IPOPT solution at N = {N} (the closed-loop tolerance is 0.05 m for both). The report's "
        f"DMS timestep of {AUTHORS_TABLE_II['dms']['substep_s']:g} s is the RK4 substep of the configuration "
        f"behind its numbers: h = {AUTHORS_TABLE_II['dms']['h_s']:g} s with {AUTHORS_TABLE_II['dms']['substeps']} "
        "substeps (Table D).",
        ["method", "source", "timestep s", "min deviation m", "integrator", "order / degree"],
    )
    for method in ("dc", "dms"):
        rep = REPORT_TABLE_II[method]
        t.rows.append(
            [
                method.upper(),
                "report",
                f"{rep['timestep_s']:g}",
                f"{rep['min_deviation_m']:g}",
                rep["integrator"],
                rep["degree"],
            ]
        )
        h = paper_h[method]
        row = next(
            (
                r
                for r in open_loop
                if r["method"] == method
                and r["backend"] == "ipopt"
                and int(r["N"]) == N
                and abs(float(r["h_s"]) - h) < 1e-12
            ),
            None,
        )
        integ, deg = (
            ("Gauss-Legendre collocation", "degree 2 (order 4)") if method == "dc" else ("explicit RK4", "order 4")
        )
        t.rows.append([method.upper(), "this study", f"{h:g}", _m(row["min_deviation_m"]) if row else "-", integ, deg])
    return t


def open_loop_table(open_loop: list[dict[str, str]]) -> ReportTable:
    t = ReportTable(
        "Table A",
        "Open-loop solves of the first set-point problem (paper weights), per method, grid and backend: "
        "wall time per solve in ms (median and interquartile range over the repeats, after one warm-up), "
        "iterations, successful solves, and the position deviation from the reference at the end of the "
        "horizon. rti: one real-time iteration (preparation + feedback) after a converged first step.",
        ["method", "N", "h s", "backend", "median ms", "IQR ms", "iterations", "ok", "end deviation m"],
    )
    key = lambda r: (r["method"], float(r["h_s"]), int(r["N"]), _BACKEND_ORDER.get(r["backend"], 9))  # noqa: E731
    for r in sorted(open_loop, key=key):
        t.rows.append(
            [
                r["method"],
                r["N"],
                f"{float(r['h_s']):g}",
                r["backend"],
                _ms(r["median_ms"]) if not r["error"] else "error",
                f"{_ms(r['p25_ms'])}-{_ms(r['p75_ms'])}" if r["median_ms"] else "-",
                _int(r["iterations_median"]),
                f"{r['successes']}/{r['repeats']}",
                _m(r["final_deviation_m"]),
            ]
        )
    return t


_BACKEND_ORDER = {b: i for i, b in enumerate(("baseline", "baseline-opti", "ipopt", "fatrop", "sqp", "rti"))}


def _preset(r: dict[str, str]) -> str:
    """The preset of a closed-loop row, with its plant when the run named one (``authors``)."""
    return f"{r['preset']} ({r['plant_kind']} plant)" if r.get("plant_kind") else r["preset"]


def closed_loop_table(closed_loop: list[dict[str, str]]) -> ReportTable:
    t = ReportTable(
        "Table B",
        "Closed-loop runs against the 1 ms RK4 plant. Step time: wall time per control step in Python "
        "until the input is known, plus the real-time iteration's preparation for the next step "
        "(mean, median, 95th percentile). 'report' columns: the report's average solve time and steps to "
        "converge for its own configuration (set-point task).",
        [
            "preset",
            "task",
            "method",
            "backend",
            "grid",
            "steps to 0.05 m",
            "mean ms",
            "median ms",
            "p95 ms",
            "failed solves",
            "in box",
            "stopped",
            "report mean ms",
            "report steps",
        ],
    )
    key = lambda r: (_preset(r), r["task"], r["method"], _BACKEND_ORDER.get(r["backend"], 9))  # noqa: E731
    for r in sorted(closed_loop, key=key):
        rep = REPORT_CLOSED_LOOP[r["method"]] if r["preset"] == "paper" and r["task"] == "setpoint" else None
        if r["error"]:
            t.rows.append(
                [_preset(r), r["task"], r["method"], r["backend"], "-", "error: " + r["error"][:60], *["-"] * 8]
            )
            continue
        t.rows.append(
            [
                _preset(r),
                r["task"],
                r["method"],
                r["backend"],
                r["grid"],
                _int(r["steps_to_converge"]) if r["steps_to_converge"] else "never",
                _ms(r["step_ms_mean"]),
                _ms(r["step_ms_median"]),
                _ms(r["step_ms_p95"]),
                r["failures"],
                _yes(r["inside_box"]),
                r["stopped"],
                f"{rep['mean_ms']:.2f}" if rep else "",
                str(rep["steps"]) if rep else "",
            ]
        )
    return t


def _spread(values: list[float]) -> str:
    """'median (min-max)' of ratios over the interleaved runs."""
    if not values:
        return "-"
    a = np.asarray(values, dtype=float)
    if len(a) == 1:
        return f"{a[0]:.2f}"
    return f"{np.median(a):.2f} ({a.min():.2f}-{a.max():.2f})"


def _cross_ratios(group: list[dict[str, str]], other: str, backend: str) -> list[float]:
    """Per interleaved run: ``other``'s median step time over ``backend``'s, both from that run."""
    by_run: dict[str, dict[str, float]] = {}
    for r in group:
        ms = num(r["median_ms"])
        if ms:
            by_run.setdefault(r["run"], {})[r["backend"]] = ms
    return [v[other] / v[backend] for v in by_run.values() if other in v and backend in v]


def _hpipm_build(rows: list[dict[str, str]]) -> str:
    """The HPIPM build of a backend's runs: '-' for a backend without one, 'not recorded' for a
    study written before the column existed."""
    if any("hpipm_build" not in r for r in rows):
        return "not recorded"
    return ", ".join(sorted({r["hpipm_build"] for r in rows if r["hpipm_build"]})) or "-"


def speedup_table(speedups: list[dict[str, str]]) -> ReportTable:
    """Table C: every backend against the report's method, from the interleaved runs (``speedups.csv``)."""
    t = ReportTable(
        "Table C",
        "Speed-up of every backend over the report's method on the closed-loop set-point task, from "
        "interleaved runs: the report's method flies, and at every step each backend solves the same "
        "state right after it (order reversed every other step). Per run, the ratio of the median step "
        "times (after the cold first step); shown as the median over the runs with (min-max). CPU: the "
        "ratio of process CPU times, which waiting for a core does not inflate; wall: of wall times, which "
        "a loaded machine inflates more for a long step than for a short one. 'x Opti form' and 'x ipopt': "
        "wall-time ratios. HPIPM: the build the backend's QP is linked against (its BLASFEO target); the "
        "fast backends' ratios depend on it (docs/study.md).",
        [
            "preset",
            "method",
            "grid",
            "backend",
            "HPIPM",
            "runs",
            "median ms",
            "x report's method (CPU)",
            "x report's method (wall)",
            "x Opti form",
            "x ipopt",
            "failed solves",
        ],
    )
    keys = sorted({(r["preset"], r["method"]) for r in speedups}, key=lambda k: (k[0], k[1] != "dms"))
    for preset, method in keys:
        group = [r for r in speedups if r["preset"] == preset and r["method"] == method]
        for b in sorted({r["backend"] for r in group}, key=lambda b: _BACKEND_ORDER.get(b, 9)):
            rows = [r for r in group if r["backend"] == b]
            med = [x for x in (num(r["median_ms"]) for r in rows) if x is not None]
            cpu = [x for x in (num(r["cpu_ratio"]) for r in rows) if x is not None]
            opti = _cross_ratios(group, "baseline-opti", b) if b != "baseline-opti" else []
            t.rows.append(
                [
                    preset,
                    method,
                    rows[0]["grid"],
                    b,
                    _hpipm_build(rows),
                    str(len(rows)),
                    _ms(str(np.median(med))) if med else "-",
                    _spread(cpu),
                    _spread([x for x in (num(r["ratio"]) for r in rows) if x is not None]),
                    _spread(opti),
                    _spread(_cross_ratios(group, "ipopt", b)),
                    str(sum(int(r["failures"] or 0) for r in rows)),
                ]
            )
    return t


def speedup_summary(
    speedups: list[dict[str, str]], preset: str, method: str, backend: str, column: str = "cpu_ratio"
) -> list[float]:
    """The per-run ratios (report's method over ``backend``; ``column``: ``cpu_ratio`` or ``ratio``,
    the wall-time one) of one preset and method."""
    return [
        x
        for r in speedups
        if (r["preset"], r["method"], r["backend"]) == (preset, method, backend)
        for x in [num(r[column])]
        if x is not None
    ]
