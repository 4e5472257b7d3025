"""Running the study: every experiment of a plan into a folder, resumable, then its report.

Every finished experiment is one JSON file under ``DIR/data/units`` (written atomically, after its
trajectory files), so an interrupted study keeps everything it measured, and ``resume`` skips what
is already there (an experiment whose recorded specification differs from the plan's is run again).
When all experiments are done the tables (CSV), figures (PNG) and the report (HTML + Markdown) are
made from those files alone, by :mod:`crazympc.experiments.study.report`.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.config import RunConfig
from crazympc.controller import ControlStep
from crazympc.dynamics import STATE
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.experiments.bench import build_for_backend
from crazympc.experiments.study.interleave import run_speedup
from crazympc.experiments.study.plan import (
    ClosedLoopUnit,
    OpenLoopUnit,
    SpeedupUnit,
    StudyPlan,
    Unit,
    trajectories_dir,
    units_dir,
)
from crazympc.experiments.study.report import write_report
from crazympc.records import jsonable, prepare_out_dir, provenance, write_atomic
from crazympc.results import trajectory_csv
from crazympc.sim.closed_loop import PlanSetpoints


@dataclass
class StudyOutcome:
    """What a study call did: the experiments it ran, skipped (resumed) and that failed."""

    out: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)


def run_study(
    plan: StudyPlan,
    out: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    cache_dir: Path | None = None,
    on_start: Callable[[Unit, float], None] | None = None,
    on_done: Callable[[Unit, float, bool], None] | None = None,
) -> StudyOutcome:
    """Run (or resume) the study into ``out`` and write its report.

    Args:
        plan: What to run.
        out: Output folder (created).
        resume: Skip experiments already recorded in ``out`` with the same specification.
        overwrite: Discard the experiments recorded in ``out`` and start again.
        cache_dir: Compile cache of the sqp/rti backends (default: the configured one).
        on_start: Called with each experiment and its estimated cost (s) before it runs.
        on_done: Called with each experiment, its estimated cost and whether it was skipped.

    Raises:
        ConfigError: ``out`` cannot be written, or it holds a study and neither ``resume`` nor
            ``overwrite`` is given.
    """
    out_dir = prepare_out_dir(out)
    udir = units_dir(out_dir)
    existing = sorted(udir.glob("*.json")) if udir.is_dir() else []
    if existing and not (resume or overwrite):
        raise ConfigError(
            f"{str(out_dir)!r} already holds {len(existing)} finished experiments of a study: pass --resume "
            f"to continue it, --overwrite to start again, or choose another --out"
        )
    if overwrite:
        for sub in (udir, trajectories_dir(out_dir)):
            if sub.is_dir():
                shutil.rmtree(sub)
    udir.mkdir(parents=True, exist_ok=True)
    trajectories_dir(out_dir).mkdir(parents=True, exist_ok=True)
    outcome = StudyOutcome(out_dir)
    write_atomic(
        out_dir / "study.json",
        json.dumps(
            jsonable(
                {"plan": plan.to_dict(), "provenance": provenance(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            ),
            indent=2,
        )
        + "\n",
    )
    for unit in plan.units():
        cost = unit.cost()
        if resume and load_unit(out_dir, unit) is not None:
            outcome.skipped.append(unit.id)
            if on_done is not None:
                on_done(unit, cost, True)
            continue
        if on_start is not None:
            on_start(unit, cost)
        t0 = time.perf_counter()
        record = _run_unit(unit, out_dir, cache_dir)
        record["elapsed_s"] = time.perf_counter() - t0
        write_atomic(udir / f"{unit.id}.json", json.dumps(jsonable(record), indent=1) + "\n")
        outcome.ran.append(unit.id)
        if record.get("error"):
            outcome.errors[unit.id] = record["error"]
        if on_done is not None:
            on_done(unit, cost, False)
    outcome.files = write_report(out_dir, plan)
    return outcome


def load_unit(out: Path, unit: Unit) -> dict[str, Any] | None:
    """The recorded result of ``unit`` in ``out``, or None if absent, unreadable or of another spec."""
    path = units_dir(out) / f"{unit.id}.json"
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if record.get("spec") != jsonable(asdict(unit)) or record.get("kind") != unit.kind:
        return None
    if unit.kind == "closed_loop" and not record.get("error"):
        files = record.get("result", {}).get("files", {})
        if not all((out / f).is_file() for f in files.values()):
            return None
    return record


def _run_unit(unit: Unit, out: Path, cache_dir: Path | None) -> dict[str, Any]:
    record: dict[str, Any] = {"id": unit.id, "kind": unit.kind, "spec": asdict(unit), "error": None}
    try:
        cfg = unit.config(cache_dir)
        record["config"] = cfg.to_dict()
        record["config_hash"] = cfg.digest()
        record["provenance"] = provenance()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if isinstance(unit, OpenLoopUnit):
                record["result"] = _open_loop(unit, cfg)
            elif isinstance(unit, SpeedupUnit):
                record["result"] = run_speedup(unit, cache_dir, build_for_backend)
            else:
                record["result"] = _closed_loop(unit, cfg, out)
    except (CrazyMpcError, RuntimeError) as exc:  # a failed build or solve is a measured outcome
        record["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
    return record


def _open_loop(unit: OpenLoopUnit, cfg: RunConfig) -> dict[str, Any]:
    t0 = time.perf_counter()
    nlp, ctrl = build_for_backend(cfg, unit.backend)
    build_s = time.perf_counter() - t0
    x0, x_ref = runner.task_states(cfg)
    walls, solver, iters, ok = [], [], [], []
    step: ControlStep | None = None
    if unit.backend == "rti":
        ctrl.reset()
        step = ctrl.step(x0, x_ref)  # the first step converges
        first_ok = step.success
    for i in range(unit.repeats + 1):  # the first is a warm-up
        if unit.backend != "rti":
            ctrl.reset()
        step = ctrl.step(x0, x_ref)
        if i == 0:
            continue
        walls.append(step.t_wall + step.t_prepare)
        solver.append(step.t_solver)
        iters.append(step.solution.iterations)
        ok.append(step.success)
    assert step is not None
    sol = step.solution
    x = np.asarray(sol.x, dtype=float)
    dev = np.linalg.norm(x[:, STATE.p] - x_ref[STATE.p], axis=1) if np.isfinite(x).all() else np.full(len(x), np.nan)
    return {
        "solve_kind": "one real-time iteration (warm)" if unit.backend == "rti" else "converged from a cold guess",
        "first_converged": first_ok if unit.backend == "rti" else None,
        "transcription": nlp.description,
        "build_s": build_s,
        "wall_ms": [1e3 * v for v in walls],
        "solver_ms": [1e3 * v for v in solver],
        "iterations": iters,
        "success": ok,
        "status": sol.status,
        "node_t_s": [k * unit.h for k in range(len(dev))],
        "deviation_m": dev.tolist(),
    }


class _SetpointRecorder:
    """Wraps a controller; after every step, the setpoint the flight path would send for it
    (:class:`~crazympc.sim.closed_loop.PlanSetpoints`: the fresh plan, the last good plan sampled
    later after a failed solve, a level hover setpoint once the controller falls back to hover)."""

    def __init__(self, inner, dynamics):
        self.inner = inner
        self.nlp = inner.nlp
        self._convert = PlanSetpoints(dynamics, inner.nlp.h)
        self.setpoints: list[dict[str, float]] = []

    def reset(self) -> None:
        self.inner.reset()

    def step(self, x: np.ndarray, x_ref: np.ndarray) -> ControlStep:
        st = self.inner.step(x, x_ref)
        self.setpoints.append(self._convert.setpoint(st).to_dict())
        return st


def _closed_loop(unit: ClosedLoopUnit, cfg: RunConfig, out: Path) -> dict[str, Any]:
    t0 = time.perf_counter()
    nlp, ctrl = build_for_backend(cfg, unit.backend)
    plant = runner.build_loop_plant(cfg, nlp.ocp)
    build_s = time.perf_counter() - t0
    rec = _SetpointRecorder(ctrl, nlp.ocp.dynamics)
    loop = runner.run_task(cfg, rec, plant, (nlp.ocp.x_min, nlp.ocp.x_max))
    run = runner.RunResult(
        cfg, nlp.description, nlp.w.numel(), nlp.g.numel(), build_s, loop, nlp.ocp.x_min, nlp.ocp.x_max
    )
    traj = f"data/closed_loop/{unit.id}.csv"
    sps = f"data/closed_loop/{unit.id}_setpoints.csv"
    write_atomic(out / traj, trajectory_csv(run))
    write_atomic(out / sps, _setpoints_csv(rec.setpoints, loop.h))
    summary = run.summary()
    step_ms = loop.step_ms()
    summary.update(
        {
            "step_ms_mean": float(np.mean(step_ms)) if len(step_ms) else None,
            "step_ms_median": float(np.median(step_ms)) if len(step_ms) else None,
            "step_ms_p95": float(np.percentile(step_ms, 95)) if len(step_ms) else None,
            "step_ms_max": float(np.max(step_ms)) if len(step_ms) else None,
            "grid": f"N={nlp.N} h={nlp.h:g}",
        }
    )
    return {"summary": summary, "files": {"trajectory": traj, "setpoints": sps}}


def _setpoints_csv(rows: list[dict[str, float]], h: float) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["step", "t_s", "roll_deg", "pitch_deg", "yawrate_deg_s", "thrust"])
    for k, r in enumerate(rows):
        w.writerow([k, f"{k * h:.6g}", *(f"{r[c]:.6g}" for c in ("roll_deg", "pitch_deg", "yawrate_deg_s", "thrust"))])
    return buf.getvalue()
