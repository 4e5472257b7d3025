"""Writing results to disk: atomically (temp file + rename), with provenance.

A results file is either complete or absent: each is written to a temporary file in the target
folder and renamed into place, so an interrupted run never leaves a half-written file.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import tempfile
from enum import Enum
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from crazympc.dynamics import STATE
from crazympc.errors import ConfigError


def prepare_out_dir(path: str | Path) -> Path:
    """Create (if needed) and check an output folder before any work starts.

    Raises:
        ConfigError: the folder cannot be created or written to.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise ConfigError(f"output folder {str(out)!r} is not writable: {exc.strerror or exc}") from None
    return out


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that the file is either the old one or the complete new one."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def provenance() -> dict[str, Any]:
    """Machine and library versions, for every results file."""
    versions = {}
    for pkg in ("crazympc", "casadi", "numpy", "scipy", "cflib"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": versions,
    }


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def trajectory_csv(run) -> str:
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


def write_run(run, out_dir: Path) -> dict[str, Path]:
    """Write a run's summary (JSON) and trajectory (CSV) into ``out_dir``; returns the paths."""
    stem = f"{run.config.preset}_{run.config.method.value}_{run.config.task_name}"
    summary = {"summary": run.summary(), "config": run.config.to_dict(), "provenance": provenance()}
    paths = {"json": out_dir / f"{stem}.json", "csv": out_dir / f"{stem}.csv"}
    write_atomic(paths["csv"], trajectory_csv(run))
    write_atomic(paths["json"], json.dumps(jsonable(summary), indent=2) + "\n")
    return paths


def jsonable(obj: Any) -> Any:
    """``obj`` with enums as their values, numpy scalars as Python numbers, tuples as lists and
    non-finite floats as ``None`` (strict JSON)."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if np.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Enum):
        return obj.value
    return obj
