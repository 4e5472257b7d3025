"""``crazympc bench``: every solver backend against the report's own method, in one process.

For each case (a transcription and grid of the set-point task) and each backend, it measures:

* build: the time to transcribe and build the solver, with generated code compiled into an empty
  cache folder (cold compile), then again from that cache (cached start);
* open loop: the solve of the first set-point problem from a cold guess, repeated, median;
* closed loop: the set-point run from rest; per-step latency (Python wall time until the input is
  known), the solver's own time, the preparation time of the real-time iteration, iterations,
  failed solves, steps to reach 0.05 m, the largest bound/constraint violation of an applied
  solution, and whether the plant stayed in the box. The first (cold) step is reported apart;
* the split of every later step of the compiled backends (``sqp``, ``rti`` and their variants):
  the time inside the glue's linearisation calls, HPIPM's solves (timed by the glue) and their
  iterations, the rest of the glue's feedback calls, and Python (the step's time minus every call
  into the glue, each timed around the ctypes call): :class:`StepSplit`.

Every case and backend is built from the same layered configuration as ``crazympc simulate``
(``config_file`` and ``overrides``, then the backend's own overrides). Speed-up ratios divide the
report baseline's median by each backend's, both measured in this run.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.baselines.report_method import ReportBaseline
from crazympc.config import Method, load_config
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.sim.closed_loop import ClosedLoopResult, LoopOptions, run_closed_loop
from crazympc.solvers.codegen import COMPILER_CALLS
from crazympc.transcription.base import Nlp


@dataclass(frozen=True)
class BenchCase:
    """One transcription and grid of the set-point task (``name``: what ``--case`` selects)."""

    label: str
    method: Method
    preset: str
    max_time: float
    quick_max_time: float
    overrides: tuple[str, ...] = ()
    name: str = ""


CASES = (
    BenchCase("dms N=20 h=0.01 (paper)", Method.DMS, "paper", 1.0, 0.3, name="dms-paper"),
    BenchCase("dms N=20 h=0.05 (fair)", Method.DMS, "fair", 2.0, 1.5, name="dms-fair"),
    BenchCase("dc GL2 N=20 h=0.05", Method.DC, "paper", 2.0, 1.5, name="dc-gl2"),
)


@dataclass(frozen=True)
class Variant:
    """A benchmarked variant of a backend.

    Attributes:
        backend: The backend it runs (``baseline``: the report's method).
        overrides: Its ``--set`` overrides.
        casadi_linearisation: Condensed collocation linearised by CasADi through its Newton solve
            (the transcription's implicit-stage description dropped) instead of by the glue's own
            implicit integrator.
        inline: The report's method with the dynamics written out as MX expressions.
    """

    backend: str
    overrides: tuple[str, ...] = ()
    casadi_linearisation: bool = False
    inline: bool = False


#: Benchmarked variants of the backends beside the backends themselves (``sqp`` and ``rti`` take
#: the configuration's defaults: Gauss-Newton, one thread, ``solver.hpipm = auto``, i.e. acados'
#: vectorised HPIPM when ``crazympc hpipm fetch`` installed it, else CasADi's).
VARIANTS = {
    "sqp-exact": Variant("sqp", ("solver.hessian='exact'",)),  # multiple shooting and condensed collocation
    "rti@casadi": Variant("rti", ("solver.hpipm='casadi'",)),  # the portable HPIPM build
    "rti-2threads": Variant("rti", ("solver.prepare_threads=2",)),  # the stage evaluations on two threads
    "sqp-casadi-lin": Variant("sqp", casadi_linearisation=True),  # Gauss-Newton, CasADi's linearisation
    "baseline-inline": Variant("baseline", inline=True),  # the report's method, dynamics inlined as MX
}
#: The backends of a default run, in table order.
BACKENDS = ("baseline", "ipopt", "fatrop", "sqp", "sqp-exact", "rti", "rti@casadi", "rti-2threads")
#: Every backend ``--backend`` can select: the default ones, then the variants run only on request.
ALL_BACKENDS = (*BACKENDS, "sqp-casadi-lin", "baseline-inline")
#: (backend, method) pairs whose closed loop is skipped (open-loop solves still measured). Empty
#: since FATROP solves multiple shooting in the lifted form (solvers/fatrop.py).
SKIP_CLOSED_LOOP: set[tuple[str, Method]] = set()


@dataclass
class BenchRow:
    case: str
    backend: str
    results: dict[str, Any] = field(default_factory=dict)


def select(
    case_names: Sequence[str] = (), backends: Sequence[str] = ()
) -> tuple[tuple[BenchCase, ...], tuple[str, ...]]:
    """The cases and backends a run measures: the named ones in the order given (repeats dropped),
    or all cases and the default backends when none is named.

    Raises:
        ConfigError: a name that is no case or backend (the message lists the allowed ones).
    """
    by_name = {c.name: c for c in CASES}
    bad = [c for c in case_names if c not in by_name]
    if bad:
        raise ConfigError(f"unknown bench case {bad[0]!r}; allowed: {', '.join(by_name)}")
    bad = [b for b in backends if b not in ALL_BACKENDS]
    if bad:
        raise ConfigError(f"unknown bench backend {bad[0]!r}; allowed: {', '.join(ALL_BACKENDS)}")
    cases = tuple(by_name[c] for c in dict.fromkeys(case_names)) or CASES
    return cases, tuple(dict.fromkeys(backends)) or BACKENDS


def _stats(values: list[float]) -> dict[str, float | None]:
    a = 1e3 * np.asarray(values, dtype=float)
    if not len(a):
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


def backend_overrides(method: Method, backend: str) -> list[str]:
    """The ``--set`` overrides that select ``backend``: a backend, ``baseline`` (the report's
    method, which keeps the IPOPT settings) or one of :data:`VARIANTS`; sqp and rti take
    collocation in its condensed form."""
    variant = VARIANTS.get(backend, Variant(backend))
    name = variant.backend
    over = [] if name == "baseline" else [f"solver.backend={name}", *variant.overrides]
    if name in ("sqp", "rti") and method is Method.DC:
        over.append("transcription.condensed=true")
    return over


def bench_config(
    case: BenchCase,
    backend: str,
    cache: Path,
    config_file: Path | None = None,
    overrides: Sequence[str] = (),
):
    """The run configuration of one row: the case's preset, ``config_file``, the case's and the
    backend's overrides, the caller's ``overrides`` (the ``--set`` of the command line) and the
    row's private compile cache, in that order."""
    over = [*case.overrides, *backend_overrides(case.method, backend), *overrides, f"solver.cache_dir='{cache}'"]
    return load_config(case.method, "setpoint", case.preset, config_file, overrides=over)


def build_for_backend(cfg, backend: str):
    """The NLP of ``cfg`` and its controller: the report's Opti/MX/IPOPT method for ``baseline``
    (and ``baseline-inline``), else the configured backend in an
    :class:`~crazympc.controller.NmpcController`."""
    variant = VARIANTS.get(backend, Variant(backend))
    dyn = runner.build_dynamics(cfg)
    ocp = runner.build_ocp(cfg, dyn)
    nlp = runner.build_transcription(cfg).transcribe(ocp)
    if variant.backend == "baseline":
        tr = cfg.transcription
        return nlp, ReportBaseline(nlp, tr.degree, tr.scheme, inline=variant.inline)
    if variant.casadi_linearisation:
        nlp = _without_implicit_stage(nlp)
    return nlp, runner.build_controller(cfg, nlp)


def _without_implicit_stage(nlp: Nlp) -> Nlp:
    if nlp.shooting is None or nlp.shooting.implicit is None:
        raise ConfigError(f"sqp-casadi-lin needs condensed collocation; the case is {nlp.description}")
    return dataclasses.replace(nlp, shooting=dataclasses.replace(nlp.shooting, implicit=None))


def run_bench(
    quick: bool = False,
    repeats: int = 5,
    loops: int = 3,
    cases: tuple[BenchCase, ...] = CASES,
    backends: tuple[str, ...] = BACKENDS,
    on_row: Callable[[BenchRow], None] | None = None,
    config_file: Path | None = None,
    overrides: Sequence[str] = (),
) -> list[BenchRow]:
    """Run the benchmark; ``on_row`` receives each finished row (to print or save as it goes).

    Raises:
        ConfigError: ``config_file`` or ``overrides`` do not make a valid configuration (checked for
            every row before anything is measured).
    """
    with tempfile.TemporaryDirectory(prefix="crazympc-bench-check-") as tmp:
        for case in cases:
            for backend in backends:
                bench_config(case, backend, Path(tmp), config_file, overrides)
    rows = []
    for case in cases:
        for backend in backends:
            row = BenchRow(case.label, backend)
            try:
                row.results = _measure(case, backend, quick, repeats, loops, config_file, tuple(overrides))
            except CrazyMpcError as exc:
                row.results = {"error": str(exc)}
            row.results["case_name"] = case.name
            rows.append(row)
            if on_row is not None:
                on_row(row)
    _ratios(rows)
    return rows


def _measure(
    case: BenchCase,
    backend: str,
    quick: bool,
    repeats: int,
    loops: int,
    config_file: Path | None,
    overrides: tuple[str, ...],
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="crazympc-bench-") as tmp:
        cfg = bench_config(case, backend, Path(tmp), config_file, overrides)
        out, nlp, ctrl = _builds(cfg, backend)
        x0, x_ref = runner.task_states(cfg)
        open_loop = []
        for _ in range(repeats + 1):  # the first is a warm-up
            ctrl.reset()
            t = time.perf_counter()
            ctrl.step(x0, x_ref)
            open_loop.append(time.perf_counter() - t)
        out["open_loop_ms"] = _stats(open_loop[1:])
        if (backend, case.method) in SKIP_CLOSED_LOOP:
            out["closed_loop"] = "skipped: the solver does not converge on this NLP"
            return out
        max_time = case.quick_max_time if quick else case.max_time
        runs, split = [], StepSplit()
        for _ in range(loops):  # the same run repeated: its per-step times pooled over the repeats
            ctrl.reset()
            runs.append(_closed_loop(cfg, nlp, ctrl, x0, x_ref, max_time, split))
        out.update(_loop_results(runs, nlp, ctrl))
        qp = _qp_of(ctrl)
        out["split"] = split.as_dict() if qp is not None else None
        out["split_ms"] = split.medians() if qp is not None else None
        return out


def _builds(cfg, backend: str) -> tuple[dict[str, Any], Nlp, Any]:
    """Build twice (cold cache, then cached); the build facts of the row and the second build."""
    calls = COMPILER_CALLS["count"]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        build_for_backend(cfg, backend)
    cold_build = time.perf_counter() - t0
    cold_calls, calls = COMPILER_CALLS["count"] - calls, COMPILER_CALLS["count"]
    t0 = time.perf_counter()
    nlp, ctrl = build_for_backend(cfg, backend)  # the same problem again: served from the cache
    cached_build = time.perf_counter() - t0
    qp = _qp_of(ctrl)
    return (
        {
            "transcription": nlp.description,
            "hpipm": qp.hpipm.describe() if qp is not None else None,
            "hpipm_build": f"{qp.hpipm.name} {qp.hpipm.target.removeprefix('TARGET_')}" if qp is not None else None,
            "build_cold_s": cold_build,
            "build_cached_s": cached_build,
            "compiler_calls_cold": cold_calls,
            "compiler_calls_cached": COMPILER_CALLS["count"] - calls,
        },
        nlp,
        ctrl,
    )


def _qp_of(ctrl):
    """The compiled QP of a controller's solver (:class:`~crazympc.solvers.hpipm_qp.HpipmOcpQp`), or None."""
    return getattr(getattr(ctrl, "solver", None), "qp", None)


@dataclass
class StepSplit:
    """Per control step after the first of each closed-loop run: the step's time (latency plus the
    preparation for the next step) and its parts, s. ``linearisation``: inside the glue's
    ``cmpc_prepare`` calls; ``qp``: HPIPM's solves, timed by the glue; ``glue_other``: the rest of
    the glue's feedback calls (step, bound check and correction); ``python``: the step's time minus
    every call into the glue. The four add up to ``step``."""

    step: list[float] = field(default_factory=list)
    linearisation: list[float] = field(default_factory=list)
    qp: list[float] = field(default_factory=list)
    qp_iterations: list[int] = field(default_factory=list)
    glue_other: list[float] = field(default_factory=list)
    python: list[float] = field(default_factory=list)
    solves: list[int] = field(default_factory=list)

    def add(self, step: float, times, solves: int) -> None:
        """One step of ``step`` s whose glue calls took ``times`` (a :class:`GlueTimes`)."""
        self.step.append(step)
        self.linearisation.append(times.prepare)
        self.qp.append(times.qp)
        self.qp_iterations.append(times.qp_iterations)
        self.glue_other.append(times.feedback - times.qp)
        self.python.append(step - times.total)
        self.solves.append(solves)

    def as_dict(self) -> dict[str, list[float] | list[int]]:
        """Per-step lists: times in ms, iterations and solves as counts."""
        ms = {f"{k}_ms": [1e3 * v for v in getattr(self, k)] for k in ("step", "linearisation", "qp", "glue_other")}
        return {**ms, "python_ms": [1e3 * v for v in self.python], "qp_iterations": self.qp_iterations,
                "solves": self.solves}  # fmt: skip

    def medians(self) -> dict[str, float | None]:
        """The medians of the parts (ms), of the QP iterations and of the µs per QP iteration."""
        if not self.step:
            return {}
        med = {f"{k}_ms": float(1e3 * np.median(getattr(self, k))) for k in ("step", "linearisation", "qp")}
        med["glue_other_ms"] = float(1e3 * np.median(self.glue_other))
        med["python_ms"] = float(1e3 * np.median(self.python))
        med["qp_iterations"] = float(np.median(self.qp_iterations))
        per = [1e6 * t / n for t, n in zip(self.qp, self.qp_iterations, strict=True) if n > 0]
        med["us_per_qp_iteration"] = float(np.median(per)) if per else None
        return med


def _closed_loop(cfg, nlp: Nlp, ctrl, x0, x_ref, max_time: float, split: StepSplit) -> ClosedLoopResult:
    """One set-point run; the glue's times of every step after the first go into ``split``."""
    qp = _qp_of(ctrl)
    if qp is not None:
        qp.times.reset()

    def on_step(res: ClosedLoopResult) -> None:
        if qp is None:
            return
        if len(res.t_wall) > 1:
            split.add(res.t_wall[-1] + res.t_prepare[-1], qp.times, res.solves[-1])
        qp.times.reset()

    return run_closed_loop(
        ctrl,
        runner.build_plant(cfg),
        x0,
        x_ref,
        LoopOptions(tol=cfg.task.tol, max_time=max_time),
        on_step=on_step,
        abort_box=(nlp.ocp.x_min, nlp.ocp.x_max),
    )


def _loop_results(runs: list[ClosedLoopResult], nlp: Nlp, ctrl) -> dict[str, Any]:
    loop = runs[0]
    ok = np.asarray(loop.success, dtype=bool)
    viol = np.asarray(loop.max_violation, dtype=float)[ok]

    def pooled(name: str) -> list[float]:  # every step after the first (cold) one, of every run
        return [t for r in runs for t in list(getattr(r, name))[1:]]

    wall, prep = pooled("t_wall"), pooled("t_prepare")
    solver = getattr(ctrl, "solver", None)
    return {
        "loops": len(runs),
        "steps": loop.steps,
        "steps_per_loop": [r.steps for r in runs],
        "steps_to_converge": loop.steps_to_converge,
        "stopped": loop.stopped,
        "failures": loop.failures,
        "first_step_ms": 1e3 * loop.t_wall[0] if loop.t_wall else None,
        "latency_ms": _stats(wall),
        "solver_ms": _stats(pooled("t_solver")),
        "prepare_ms": _stats(prep),
        "step_total_ms": _stats(list(np.add(wall, prep))),
        "iterations_median": float(np.median(pooled("iterations"))) if loop.steps > 1 else None,
        "max_violation_applied": float(np.nanmax(viol)) if len(viol) and np.isfinite(viol).any() else None,
        "inside_box": loop.inside_box(nlp.ocp.x_min, nlp.ocp.x_max),
        "plant_bound_excursion": loop.bound_excursion(nlp.ocp.x_min, nlp.ocp.x_max),
        # RTI steps whose first input was corrected back inside a hard bound, all loops together:
        "rti_corrections": getattr(solver, "corrections", None),
        # exact-Hessian iterations taken again with the curvature weighted down, all loops:
        "gauss_newton_fallbacks": getattr(solver, "gauss_newton_fallbacks", None),
        # QPs solved again with the robust preset after the configured one failed, all loops:
        "qp_robust_retries": getattr(solver, "robust_retries", None),
    }


def _ratios(rows: list[BenchRow]) -> None:
    base = {r.case: r.results for r in rows if r.backend == "baseline"}
    for r in rows:
        b = base.get(r.case, {})
        for key in ("step_total_ms", "open_loop_ms"):
            num = (b.get(key) or {}).get("median") if isinstance(b.get(key), dict) else None
            den = (r.results.get(key) or {}).get("median") if isinstance(r.results.get(key), dict) else None
            r.results[f"speedup_{key.removesuffix('_ms')}"] = num / den if num and den else None
