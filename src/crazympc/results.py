"""A closed-loop run's files: its summary (JSON, with configuration and provenance) and trajectory (CSV).

Written atomically with :mod:`crazympc.records`: a file is complete or absent.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from crazympc.dynamics import STATE
from crazympc.records import jsonable, provenance, write_atomic
from crazympc.runner import RunResult


def trajectory_csv(run: RunResult) -> str:
    """One row per plant state: time, state, applied input, planned input, deviation, solver record
    (solver-internal, wall-clock latency and real-time-iteration preparation times in ms), and the
    reference position at that time (m)."""
    lp = run.loop
    p_ref = getattr(lp, "p_ref", None) or [lp.x_ref[:3]] * len(lp.x)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "step",
            "t_s",
            *STATE.names,
            "u1",
            "u2",
            "u3",
            "u4",
            "u1_planned",
            "u2_planned",
            "u3_planned",
            "u4_planned",
            "deviation_m",
            "solve_ms",
            "wall_ms",
            "iterations",
            "solves",
            "success",
            "source",
            "status",
            "prepare_ms",
            "px_ref",
            "py_ref",
            "pz_ref",
        ]
    )
    for k in range(len(lp.x)):
        row: list[Any] = [k, f"{lp.t[k]:.6g}", *(f"{v:.10g}" for v in lp.x[k])]
        if k < lp.steps:
            row += [f"{v:.10g}" for v in lp.u[k]] + [f"{v:.10g}" for v in lp.u_planned[k]]
            row += [
                f"{lp.deviation[k]:.10g}",
                f"{1e3 * lp.t_solver[k]:.6g}",
                f"{1e3 * lp.t_wall[k]:.6g}",
                lp.iterations[k],
                lp.solves[k],
                int(lp.success[k]),
                lp.source[k],
                lp.status[k],
                f"{1e3 * lp.t_prepare[k]:.6g}",
            ]
        else:
            row += [""] * 8 + [f"{lp.deviation[k]:.10g}"] + [""] * 8
        row += [f"{v:.10g}" for v in p_ref[k]]
        w.writerow(row)
    return buf.getvalue()


def write_run(run: RunResult, out_dir: Path) -> dict[str, Path]:
    """Write a run's summary (JSON) and trajectory (CSV) into ``out_dir``; returns the paths."""
    stem = f"{run.config.preset}_{run.config.method.value}_{run.config.task_name}"
    summary = {"summary": run.summary(), "config": run.config.to_dict(), "provenance": provenance()}
    paths = {"json": out_dir / f"{stem}.json", "csv": out_dir / f"{stem}.csv"}
    write_atomic(paths["csv"], trajectory_csv(run))
    write_atomic(paths["json"], json.dumps(jsonable(summary), indent=2) + "\n")
    return paths
