"""``crazympc study``: the seed report's experiments, measured here, and a fair comparison beside them.

The study is a list of *experiments*, each small and independent:

* open loop (the report's Section VI-A): the first set-point NLP, from rest at (0, 0, 0) to
  (-0.5, 0.5, 0.5), solved for one method, horizon N, step h and solver backend, repeated; the
  solve time (median and spread) and the deviation from the reference along the solution;
* closed loop (Section VI-B): one preset (``paper``: the report's own settings, ``fair``: both
  methods on the same grid), task, method and backend, flown against the finer plant; every state,
  input, plan-derived setpoint and per-step time.

Every finished experiment is one JSON file under ``DIR/data/units`` (written atomically, after its
trajectory files), so an interrupted study keeps everything it measured, and ``resume`` skips what
is already there (an experiment whose recorded specification differs from the plan's is run again).
When all experiments are done the tables (CSV), figures (PNG) and the report (HTML + Markdown) are
made from those files alone, by :mod:`crazympc.experiments.study_report`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.config import Method, RunConfig, load_config
from crazympc.controller import ControlStep
from crazympc.dynamics import STATE
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.experiments.bench import backend_overrides, build_for_backend
from crazympc.records import jsonable, prepare_out_dir, provenance, write_atomic
from crazympc.results import trajectory_csv
from crazympc.sim.closed_loop import PlanSetpoints

#: Every solver backend of the project, and the report's own method ("baseline").
BACKENDS = ("baseline", "ipopt", "fatrop", "sqp", "rti")
METHODS = (Method.DMS.value, Method.DC.value)
#: The report's closed-loop numbers (its Section VI-B): average solve time per step, steps to converge.
REPORT_CLOSED_LOOP = {"dms": {"mean_ms": 75.80, "steps": 84}, "dc": {"mean_ms": 31.39, "steps": 15}}
#: The report's Table II, as printed (its DMS timestep contradicts its text, which says 0.01 s; RK4 is
#: fourth order, not "degree 3": docs/model.md, errata).
REPORT_TABLE_II = {
    "dc": {"timestep_s": 0.05, "min_deviation_m": 0.05, "integrator": "Collocation", "degree": "2"},
    "dms": {"timestep_s": 0.05, "min_deviation_m": 0.05, "integrator": "Explicit RK4", "degree": "3"},
}
#: (backend, method) pairs not run, with the reason. Empty since FATROP solves multiple shooting
#: in the lifted form (solvers/fatrop.py).
SKIPPED: dict[tuple[str, str], str] = {}
#: The report's method on the paper DMS set-point task: its NLPs are infeasible from about step 104
#: (1.04 s) and IPOPT with its defaults then needs 130-210 iterations, 0.6-1.0 s, to declare each of
#: them infeasible (measured, steps 104-111); the baseline is a speed reference, so it flies the
#: first second only.
BASELINE_PAPER_DMS_MAX_TIME = 1.0


#: Rough seconds per solve at N = 20 (multiple shooting), for the progress bar's time estimate only.
_SOLVE_S_ESTIMATE = {"baseline": 0.08, "ipopt": 0.05, "fatrop": 0.08, "sqp": 0.02, "rti": 0.004}


@dataclass(frozen=True)
class OpenLoopUnit:
    """The first set-point NLP at one grid, solved ``repeats`` times by one backend.

    Converged backends solve from a cold guess (rest at x0, hover input) each time; ``rti`` first
    converges once (its first step), then each repeat is one real-time iteration (preparation and
    feedback) from the previous one at the same state: the cost of one step, not of a solve.
    """

    method: str
    N: int
    h: float
    backend: str
    repeats: int

    kind = "open_loop"

    @property
    def id(self) -> str:
        return f"ol_{self.method}_N{self.N}_h{self.h:g}_{self.backend}"

    @property
    def label(self) -> str:
        return f"open loop {self.method} N={self.N} h={self.h:g} {self.backend}"

    def config(self, cache_dir: Path | None) -> RunConfig:
        over = [f"transcription.N={self.N}", f"transcription.h={self.h!r}"]
        over += backend_overrides(Method(self.method), self.backend)
        if cache_dir is not None:
            over.append(f"solver.cache_dir='{cache_dir}'")
        return load_config(self.method, "setpoint", "paper", overrides=over)

    def cost(self) -> float:
        """A rough time estimate, s (for the progress bar)."""
        per = _SOLVE_S_ESTIMATE[self.backend]
        scale = (self.N / 20) * (2.0 if self.method == "dc" else 1.0)
        build = 2.0 if self.backend in ("sqp", "rti") else 0.3 * scale
        return build + per * scale * (self.repeats + 2)


@dataclass(frozen=True)
class ClosedLoopUnit:
    """One closed-loop run: preset, task, method, backend (and a time limit if not the task's)."""

    preset: str
    task: str
    method: str
    backend: str
    max_time: float | None = None

    kind = "closed_loop"

    @property
    def id(self) -> str:
        return f"cl_{self.preset}_{self.task}_{self.method}_{self.backend}"

    @property
    def label(self) -> str:
        return f"closed loop {self.preset} {self.task} {self.method} {self.backend}"

    def config(self, cache_dir: Path | None) -> RunConfig:
        over = backend_overrides(Method(self.method), self.backend)
        if self.max_time is not None:
            over.append(f"task.max_time={self.max_time!r}")
        if cache_dir is not None:
            over.append(f"solver.cache_dir='{cache_dir}'")
        return load_config(self.method, self.task, self.preset, overrides=over)

    def cost(self) -> float:
        cfg = load_config(self.method, self.task, self.preset)
        steps = (self.max_time or cfg.task.max_time) / cfg.transcription.h
        if self.task == "setpoint":
            steps = min(steps, 40 if cfg.transcription.h >= 0.05 else 150)
        per = _SOLVE_S_ESTIMATE[self.backend]
        return (2.0 if self.backend in ("sqp", "rti") else 0.5) + steps * per * (2.0 if self.method == "dc" else 1.0)


Unit = OpenLoopUnit | ClosedLoopUnit


@dataclass(frozen=True)
class StudyPlan:
    """What the study runs.

    Attributes:
        quick: The reduced grid (CI).
        N_grid: Horizons of the solve-time-vs-N sweep (the report's Figs. 3 and 4).
        h_for_N: Steps of that sweep, s.
        h_grid: Steps of the solve-time-vs-h sweep at ``N_for_h`` (Fig. 5), s.
        N_for_h: Horizon of that sweep.
        repeats: Open-loop solves per point (after one warm-up solve).
        backends: Solver backends (and ``baseline``, the report's own method).
        presets, tasks: Closed-loop configurations and tasks.
        hover_backends: Backends flown on the hover tasks (None: all).
        paper_dms_max_time: Time limit of the paper DMS set-point runs, s (None: the task's 3 s);
            their NLPs turn infeasible at about 1.04 s, so 1.1 s still shows the failure.
        hover_max_time: Time limit of the hover runs, s (None: the task's).
        baseline_max_time: Time limit of the report method's closed-loop runs, s (None: as the
            others; it is a speed reference, its trajectory is IPOPT's).
    """

    quick: bool = False
    N_grid: tuple[int, ...] = (5, 10, 20, 40, 80)
    h_for_N: tuple[float, ...] = (0.01, 0.05)
    h_grid: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1)
    N_for_h: int = 20
    repeats: int = 5
    backends: tuple[str, ...] = BACKENDS
    presets: tuple[str, ...] = ("paper", "fair")
    tasks: tuple[str, ...] = ("setpoint", "hover", "hover-perturbed")
    hover_backends: tuple[str, ...] | None = None
    paper_dms_max_time: float | None = None
    hover_max_time: float | None = None
    baseline_max_time: float | None = None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.backends) - set(BACKENDS))
        if unknown:
            raise ConfigError(f"study backends {unknown} are unknown; allowed: {list(BACKENDS)}")
        if "ipopt" not in self.backends:
            raise ConfigError("the study needs the ipopt backend: it is the reference of every comparison")
        if self.repeats < 1:
            raise ConfigError(f"study repeats must be >= 1, got {self.repeats!r}")

    @classmethod
    def full(cls) -> StudyPlan:
        return cls()

    @classmethod
    def quick_plan(cls) -> StudyPlan:
        """The reduced grid: every figure and table, fewer points and repeats (under 2 min on 2 cores)."""
        return cls(
            quick=True,
            N_grid=(5, 20),
            h_for_N=(0.01, 0.05),
            h_grid=(0.01, 0.05),
            repeats=2,
            tasks=("setpoint", "hover-perturbed"),
            hover_backends=("ipopt",),
            paper_dms_max_time=1.1,
            hover_max_time=1.5,
            baseline_max_time=0.6,
        )

    def units(self) -> list[Unit]:
        """Every experiment, in the order they run (open loop first)."""
        grid: list[tuple[int, float]] = [(n, h) for h in self.h_for_N for n in self.N_grid]
        grid += [(self.N_for_h, h) for h in self.h_grid if (self.N_for_h, h) not in grid]
        out: list[Unit] = []
        for n, h in grid:
            for method in METHODS:
                for backend in self.backends:
                    if (backend, method) not in SKIPPED:
                        out.append(OpenLoopUnit(method, n, h, backend, self.repeats))
        for preset in self.presets:
            for task in self.tasks:
                for method in METHODS:
                    for backend in self.backends:
                        if (backend, method) in SKIPPED or (backend == "baseline" and task != "setpoint"):
                            continue
                        if (
                            task != "setpoint"
                            and self.hover_backends is not None
                            and backend not in self.hover_backends
                        ):
                            continue
                        limit = self.hover_max_time if task != "setpoint" else None
                        if preset == "paper" and method == "dms" and task == "setpoint":
                            limit = self.paper_dms_max_time
                            if backend == "baseline":
                                limit = min(limit or math.inf, BASELINE_PAPER_DMS_MAX_TIME)
                        if backend == "baseline" and self.baseline_max_time is not None:
                            limit = min(limit or math.inf, self.baseline_max_time)
                        out.append(ClosedLoopUnit(preset, task, method, backend, limit))
        return out

    def to_dict(self) -> dict[str, Any]:
        return jsonable(asdict(self))


@dataclass
class StudyOutcome:
    """What a study call did: the experiments it ran, skipped (resumed) and that failed."""

    out: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)


def units_dir(out: Path) -> Path:
    return out / "data" / "units"


def trajectories_dir(out: Path) -> Path:
    return out / "data" / "closed_loop"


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
    from crazympc.experiments.study_report import write_report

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
    plant = runner.build_plant(cfg)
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
