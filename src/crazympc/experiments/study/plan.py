"""What ``crazympc study`` runs: its experiments (*units*) and the plan that lists them.

The study is a list of *experiments*, each small and independent:

* open loop (the report's Section VI-A): the first set-point NLP, from rest at (0, 0, 0) to
  (-0.5, 0.5, 0.5), solved for one method, horizon N, step h and solver backend, repeated; the
  solve time (median and spread) and the deviation from the reference along the solution;
* closed loop (Section VI-B): one preset (``paper``: the report's own settings, ``fair``: both
  methods on the same grid, ``authors``: the configuration behind the report's numbers), task, method
  and backend, flown against the finer plant (or, as the authors measured, against the NLP's own
  prediction); every state, input, plan-derived setpoint and per-step time;
* interleaved speed-ups: the report's method and every backend solving at the same states, one after
  the other at every step (A B C ... A B C ...), repeated, so that load drifting during the study
  moves all of them together and their ratios hold still.

Three plans: :meth:`StudyPlan.quick_plan` (CI's, smallest), :meth:`StudyPlan.default_plan` (the
default ``crazympc study``: every figure and table, fewer points and repeats) and :meth:`StudyPlan.full`
(``--full``: the whole grid). Each experiment knows its configuration and a rough cost;
:mod:`crazympc.experiments.study.run` runs them, and the report reads their records from the folders
named here (:func:`units_dir`, :func:`trajectories_dir`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from crazympc.config import Method, RunConfig, load_config
from crazympc.errors import ConfigError
from crazympc.experiments.bench import backend_overrides
from crazympc.records import jsonable

#: Every solver backend of the project, and the report's own method as its authors ran it ("baseline":
#: SX nlpsol, unshifted warm start; crazympc.baselines.report_method).
BACKENDS = ("baseline", "ipopt", "fatrop", "sqp", "rti")
#: The report's method in its Opti/MX form: a second, slower reference, timed in the interleaved runs
#: beside the faithful one (every "x report's method" ratio is against "baseline").
SECOND_REFERENCE = "baseline-opti"
METHODS = (Method.DMS.value, Method.DC.value)
#: The report's closed-loop numbers (its Section VI-B): average solve time per step, steps to converge.
REPORT_CLOSED_LOOP = {"dms": {"mean_ms": 75.80, "steps": 84}, "dc": {"mean_ms": 31.39, "steps": 15}}
#: The report's Table II, as printed (its DMS timestep contradicts its text, which says 0.01 s; RK4 is
#: fourth order, not "degree 3": docs/model.md, errata).
REPORT_TABLE_II = {
    "dc": {"timestep_s": 0.05, "min_deviation_m": 0.05, "integrator": "Collocation", "degree": "2"},
    "dms": {"timestep_s": 0.05, "min_deviation_m": 0.05, "integrator": "Explicit RK4", "degree": "3"},
}
#: Backends flown on the ``authors`` preset, and its two plants: the NLP's own prediction (what the
#: report measured) and the real, finer plant.
AUTHORS_BACKENDS: tuple[str, ...] = ("ipopt", "baseline")
#: The quick plan's backends: the reference, the report's method and the fastest path (the other
#: backends are compared with IPOPT by their own tests, tests/integration/test_sqp.py, test_fatrop.py).
QUICK_BACKENDS: tuple[str, ...] = ("baseline", "ipopt", "rti")
REAL_PLANT = "real"
AUTHORS_PLANTS = ("prediction", REAL_PLANT)
#: (backend, method) pairs not run, with the reason. Empty since FATROP solves multiple shooting
#: in the lifted form (solvers/fatrop.py).
SKIPPED: dict[tuple[str, str], str] = {}
#: The report's method on the paper DMS set-point task: its NLPs turn infeasible after about a second
#: of flight, and IPOPT with its defaults then takes hundreds of iterations to declare each of them
#: infeasible; the baseline is a speed reference, so it flies the first second only (s).
BASELINE_PAPER_DMS_MAX_TIME = 1.0


#: Rough seconds per solve at N = 20 (multiple shooting), for the progress bar's time estimate only.
_SOLVE_S_ESTIMATE = {
    "baseline": 0.08,
    "baseline-opti": 0.1,
    "ipopt": 0.05,
    "fatrop": 0.08,
    "sqp": 0.02,
    "rti": 0.004,
}
#: The report's "0.05 s" DMS timestep (its Table II), explained: in the configuration behind its numbers
#: both methods run at h = 0.1 s, and multiple shooting integrates each interval with 2 RK4 substeps of
#: 0.05 s (docs/model.md, "The authors' problem in crazympc").
AUTHORS_TABLE_II = {
    "dms": {"h_s": 0.1, "substeps": 2, "substep_s": 0.05, "tol_m": 0.01},
    "dc": {"h_s": 0.1, "substeps": 1, "substep_s": 0.1, "tol_m": 0.01},
}
#: What the authors' published code gives on their configuration (the same notes): solves to reach
#: 0.05 m and 0.01 m, and the step count their stopping rule prints ("converged in N steps").
AUTHORS_CODE = {
    "dms": {"solves_to_0.05m": 7, "solves_to_0.01m": 10, "converged_in_steps": 64},
    "dc": {"solves_to_0.05m": 8, "solves_to_0.01m": 15, "converged_in_steps": 66},
}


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
    """One closed-loop run: preset, task, method, backend (and a time limit if not the task's).

    ``plant_kind``: None or ``real`` fly the configured (finer) plant, ``prediction`` the NLP's own
    predicted next state (``plant.kind``); ``stop_rule``: the task's stopping rule if not the preset's
    (``task.stop_rule``)."""

    preset: str
    task: str
    method: str
    backend: str
    max_time: float | None = None
    plant_kind: str | None = None
    stop_rule: str | None = None

    kind = "closed_loop"

    @property
    def id(self) -> str:
        tail = f"_{self.plant_kind}" if self.plant_kind else ""
        return f"cl_{self.preset}_{self.task}_{self.method}_{self.backend}{tail}"

    @property
    def label(self) -> str:
        tail = f" ({self.plant_kind} plant)" if self.plant_kind else ""
        return f"closed loop {self.preset} {self.task} {self.method} {self.backend}{tail}"

    def config(self, cache_dir: Path | None) -> RunConfig:
        over = backend_overrides(Method(self.method), self.backend)
        if self.max_time is not None:
            over.append(f"task.max_time={self.max_time!r}")
        if self.plant_kind not in (None, REAL_PLANT):
            over.append(f"plant.kind='{self.plant_kind}'")
        if self.stop_rule is not None:
            over.append(f"task.stop_rule='{self.stop_rule}'")
        if cache_dir is not None:
            over.append(f"solver.cache_dir='{cache_dir}'")
        return load_config(self.method, self.task, self.preset, overrides=over)

    def cost(self) -> float:
        cfg = load_config(self.method, self.task, self.preset)
        steps = (self.max_time or cfg.task.max_time) / cfg.transcription.h
        if self.task == "setpoint":
            steps = min(steps, 40 if cfg.transcription.h >= 0.05 else 150)
        if self.stop_rule == "count":  # more than 50 steps below the tolerance, after reaching it
            steps = 70
        per = _SOLVE_S_ESTIMATE.get(self.backend, 0.08)
        return (2.0 if self.backend in ("sqp", "rti") else 0.5) + steps * per * (2.0 if self.method == "dc" else 1.0)


@dataclass(frozen=True)
class SpeedupUnit:
    """Interleaved speed-ups on one preset's set-point task: the report's method (``reference``) flies
    the closed loop, and at every step each backend solves at the same measured state right after it
    (the order reversed every other step), each warm-started from its own previous solve; ``repeats``
    such runs from rest, each ``max_time`` s long. A ratio is taken within one run, so a change of the
    machine's load moves both of its terms."""

    preset: str
    method: str
    backends: tuple[str, ...]
    repeats: int
    max_time: float
    reference: str = "baseline"

    kind = "speedup"

    @property
    def id(self) -> str:
        return f"sp_{self.preset}_{self.method}"

    @property
    def label(self) -> str:
        return f"interleaved speed-ups {self.preset} {self.method} x{self.repeats}"

    def backend_config(self, backend: str, cache_dir: Path | None) -> RunConfig:
        over = [*backend_overrides(Method(self.method), backend), f"task.max_time={self.max_time!r}"]
        if cache_dir is not None:
            over.append(f"solver.cache_dir='{cache_dir}'")
        return load_config(self.method, "setpoint", self.preset, overrides=over)

    def config(self, cache_dir: Path | None) -> RunConfig:
        """The reference's configuration (the one that flies)."""
        return self.backend_config(self.reference, cache_dir)

    def cost(self) -> float:
        h = load_config(self.method, "setpoint", self.preset).transcription.h
        per = sum(_SOLVE_S_ESTIMATE.get(b, 0.08) for b in (self.reference, *self.backends))
        return 3.0 + self.repeats * (self.max_time / h) * per * (2.0 if self.method == "dc" else 1.0)


Unit = OpenLoopUnit | ClosedLoopUnit | SpeedupUnit


@dataclass(frozen=True)
class StudyPlan:
    """What the study runs.

    Attributes:
        quick: The reduced grid (CI).
        name: Which plan: ``quick``, ``default`` or ``full`` (shown in the report's heading).
        N_grid: Horizons of the solve-time-vs-N sweep (the report's Figs. 3 and 4).
        h_for_N: Steps of that sweep, s.
        h_grid: Steps of the solve-time-vs-h sweep at ``N_for_h`` (Fig. 5), s.
        N_for_h: Horizon of that sweep.
        repeats: Open-loop solves per point (after one warm-up solve).
        backends: Solver backends (and ``baseline``, the report's own method).
        presets, tasks: Closed-loop configurations and tasks.
        hover_backends: Backends flown on the hover tasks (None: all).
        paper_dms_max_time: Time limit of the paper DMS set-point runs, s (None: the task's 3 s);
            their NLPs turn infeasible at about 1.04 s, so 1.06 s still shows the failure (two failed
            steps; each takes IPOPT long to declare infeasible).
        hover_max_time: Time limit of the hover runs, s (None: the task's).
        baseline_max_time: Time limit of the report method's closed-loop runs, s (None: as the
            others; it is a speed reference, its trajectory is IPOPT's).
        speedup_repeats: Interleaved runs per preset and method (the spread of every speed-up).
        speedup_steps: Controller steps of each interleaved run (the same in every plan: a ratio
            depends on the stretch of the flight it is measured on, so the plans measure the same one).
        authors_backends: Backends flown on the ``authors`` preset's set-point task with its own
            stopping rule, once against the NLP's own prediction (as the report measured) and once
            against the real plant; empty: no ``authors`` runs.
    """

    quick: bool = False
    name: str = "full"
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
    speedup_repeats: int = 5
    speedup_steps: int = 10
    authors_backends: tuple[str, ...] = AUTHORS_BACKENDS

    def __post_init__(self) -> None:
        unknown = sorted((set(self.backends) | set(self.authors_backends)) - set(BACKENDS))
        if unknown:
            raise ConfigError(f"study backends {unknown} are unknown; allowed: {list(BACKENDS)}")
        if "ipopt" not in self.backends:
            raise ConfigError("the study needs the ipopt backend: it is the reference of every comparison")
        for name in ("repeats", "speedup_repeats", "speedup_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"study {name} must be >= 1, got {getattr(self, name)!r}")

    @classmethod
    def full(cls) -> StudyPlan:
        """The whole grid (``crazympc study --full``)."""
        return cls()

    @classmethod
    def default_plan(cls) -> StudyPlan:
        """The default ``crazympc study``: every figure and table of the full grid, at fewer points,
        fewer repeats and shorter runs."""
        return cls(
            name="default",
            N_grid=(5, 10, 20),
            h_for_N=(0.01, 0.05),
            h_grid=(0.01, 0.05, 0.1),
            repeats=3,
            hover_backends=("ipopt",),
            paper_dms_max_time=1.06,
            hover_max_time=2.0,
            baseline_max_time=1.0,
            speedup_repeats=3,
            speedup_steps=10,
        )

    @classmethod
    def quick_plan(cls) -> StudyPlan:
        """The reduced grid (CI's): every figure and table, fewest points and repeats."""
        return cls(
            quick=True,
            name="quick",
            backends=QUICK_BACKENDS,
            authors_backends=("ipopt",),
            N_grid=(5, 20),
            h_for_N=(0.01, 0.05),
            h_grid=(0.01, 0.05),
            repeats=2,
            tasks=("setpoint", "hover-perturbed"),
            hover_backends=("ipopt",),
            paper_dms_max_time=1.06,
            hover_max_time=1.0,
            baseline_max_time=0.6,
            speedup_repeats=1,
            speedup_steps=10,
        )

    def units(self) -> list[Unit]:
        """Every experiment, in the order they run (open loop, closed loop, authors, speed-ups)."""
        return [*self._open_loop_units(), *self._closed_loop_units(), *self._authors_units(), *self._speedup_units()]

    def _open_loop_units(self) -> list[Unit]:
        grid: list[tuple[int, float]] = [(n, h) for h in self.h_for_N for n in self.N_grid]
        grid += [(self.N_for_h, h) for h in self.h_grid if (self.N_for_h, h) not in grid]
        return [
            OpenLoopUnit(method, n, h, backend, self.repeats)
            for n, h in grid
            for method in METHODS
            for backend in self.backends
            if (backend, method) not in SKIPPED
        ]

    def _closed_loop_units(self) -> list[Unit]:
        out: list[Unit] = []
        for preset in self.presets:
            for task in self.tasks:
                for method in METHODS:
                    for backend in self.backends:
                        if (backend, method) in SKIPPED or (backend.startswith("baseline") and task != "setpoint"):
                            continue
                        if (
                            task != "setpoint"
                            and self.hover_backends is not None
                            and backend not in self.hover_backends
                        ):
                            continue
                        out.append(
                            ClosedLoopUnit(preset, task, method, backend, self._limit(preset, task, method, backend))
                        )
        return out

    def _limit(self, preset: str, task: str, method: str, backend: str) -> float | None:
        limit = self.hover_max_time if task != "setpoint" else None
        if preset == "paper" and method == "dms" and task == "setpoint":
            limit = self.paper_dms_max_time
            if backend.startswith("baseline"):
                limit = min(limit or math.inf, BASELINE_PAPER_DMS_MAX_TIME)
        if backend.startswith("baseline") and self.baseline_max_time is not None:
            limit = min(limit or math.inf, self.baseline_max_time)
        return limit

    def _authors_units(self) -> list[Unit]:
        """The ``authors`` preset's set-point task, both ways, with its stopping rule (no time limit
        of the plan: the count rule ends it)."""
        return [
            ClosedLoopUnit("authors", "setpoint", method, backend, None, plant_kind, "count")
            for plant_kind in AUTHORS_PLANTS
            for method in METHODS
            for backend in self.authors_backends
        ]

    def _speedup_units(self) -> list[Unit]:
        if "baseline" not in self.backends:
            return []
        others = (SECOND_REFERENCE, *(b for b in self.backends if b != "baseline"))
        out: list[Unit] = []
        for preset in self.presets:
            for method in METHODS:
                h = load_config(method, "setpoint", preset).transcription.h
                out.append(SpeedupUnit(preset, method, others, self.speedup_repeats, round(self.speedup_steps * h, 9)))
        return out

    def to_dict(self) -> dict[str, Any]:
        return jsonable(asdict(self))


def units_dir(out: Path) -> Path:
    """The folder of a study's experiment records (one JSON file per finished experiment)."""
    return out / "data" / "units"


def trajectories_dir(out: Path) -> Path:
    """The folder of a study's closed-loop trajectory and setpoint CSVs."""
    return out / "data" / "closed_loop"
