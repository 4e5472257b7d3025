"""``crazympc bench``: every solver backend against the report's own method, in one process.

The report's method is ``baseline``: as its authors ran it (SX ``nlpsol``, every bound in lbx/ubx,
an unshifted warm start, ``crazympc.baselines.authors_method``); ``baseline-opti`` is its ``Opti``/MX
form, a second, labelled reference (``crazympc.baselines.report_method``).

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
  into the glue, each timed around the ctypes call; for the ``rti`` C core, whose one call per step
  times its own parts with the glue's clock, the step minus the call's own time: the call's
  overhead): :class:`StepSplit`;
* the cost in the horizon: ``rti-N80`` and ``rti@casadi-N80`` fly the same run at N = 80 beside
  the N = 20 rows, interleaved with them; every closed-loop step's CPU time (of the thread that
  steps, which a load on the machine does not inflate as it does wall time) is recorded too.

Every case and backend is built from the same layered configuration as ``crazympc simulate``
(``config_file`` and ``overrides``, then the backend's own overrides). The backends of a case run
interleaved (every backend's repeat i, then every backend's repeat i + 1), and a speed-up is the
ratio of the baseline's repeat i to the backend's repeat i, reported over the repeats as min /
median / max (:func:`pair_ratios`): a load drifting during the run moves both sides of a pair.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.baselines.report_method import ReportForm, build_report_method
from crazympc.config import Method, load_config
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.sim.closed_loop import ClosedLoopResult, LoopOptions, run_closed_loop
from crazympc.solvers.codegen import COMPILER_CALLS
from crazympc.solvers.hpipm_lib import build_label
from crazympc.solvers.ipopt import clear_derivatives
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
        report_form: The form of the report's method a ``baseline`` variant builds.
        inline: The report's Opti form with the dynamics written out as MX expressions.
    """

    backend: str
    overrides: tuple[str, ...] = ()
    casadi_linearisation: bool = False
    report_form: ReportForm = ReportForm.NLPSOL
    inline: bool = False


#: The longer horizon of the cost-in-the-horizon rows (``*-N80``), against the cases' N = 20.
LONG_N = 80

#: Benchmarked variants of the backends beside the backends themselves (``sqp`` and ``rti`` take
#: the configuration's defaults: Gauss-Newton, one thread, ``solver.hpipm = auto``, i.e. acados'
#: vectorised HPIPM when ``crazympc hpipm fetch`` installed it, else CasADi's; ``rti`` runs its C
#: core, one call per step).
VARIANTS = {
    "sqp-exact": Variant("sqp", ("solver.hessian='exact'",)),  # multiple shooting and condensed collocation
    "rti@casadi": Variant("rti", ("solver.hpipm='casadi'",)),  # the portable HPIPM build
    "rti-2threads": Variant("rti", ("solver.prepare_threads=2",)),  # the stage evaluations on two threads
    "rti-python": Variant("rti", ("solver.rti_core=false",)),  # the Python-driven step (the C core's reference)
    "rti-N80": Variant("rti", (f"transcription.N={LONG_N}",)),  # the cost in the horizon
    "rti@casadi-N80": Variant("rti", ("solver.hpipm='casadi'", f"transcription.N={LONG_N}")),
    # the project's Riccati QP instead of HPIPM (multiple shooting; collocation's rows: an error row)
    "rti-riccati": Variant("rti", ("solver.qp_method='riccati'",)),
    "rti-riccati-N80": Variant("rti", ("solver.qp_method='riccati'", f"transcription.N={LONG_N}")),
    "sqp-casadi-lin": Variant("sqp", casadi_linearisation=True),  # Gauss-Newton, CasADi's linearisation
    "baseline-opti": Variant("baseline", report_form=ReportForm.OPTI),  # the report's method on Opti/MX
    "baseline-inline": Variant("baseline", report_form=ReportForm.OPTI, inline=True),  # ... dynamics inline MX
}
#: The RTI's HPIPM settings one at a time, run on request (``--backend``; the HPIPM build by ``--set
#: solver.hpipm=...``): the measurement behind the defaults in docs/solvers.md.
HPIPM_VARIANTS = {
    **{
        f"rti-{mode}": Variant("rti", (f"solver.qp_mode='{mode}'",))
        for mode in ("speed_abs", "speed", "balance", "robust")
    },
    **{f"rti-tol{tol}": Variant("rti", (f"solver.rti_qp_tol={tol}",)) for tol in ("1e-8", "1e-6", "1e-5", "1e-4")},
    **{f"rti-mu0={mu}": Variant("rti", (f"solver.qp_mu0={mu}",)) for mu in ("1", "1e2")},
    **{f"rti-warm{w}": Variant("rti", (f"solver.qp_warm_start={w}",)) for w in (1, 2)},
    **{f"rti-cond{n}": Variant("rti", (f"solver.qp_cond_horizon={n}",)) for n in (10, 5, 0)},
    f"rti-N{LONG_N}-cond20": Variant("rti", (f"transcription.N={LONG_N}", "solver.qp_cond_horizon=20")),
}
VARIANTS.update(HPIPM_VARIANTS)
#: What every speed-up is against: the report's method as its authors ran it.
REFERENCE = "baseline"
#: The second, labelled reference of the ``*_vs_opti`` speed-ups: the report's method on Opti/MX.
OPTI_REFERENCE = "baseline-opti"
#: The backends of a default run, in table order.
BACKENDS = (
    "baseline",
    "baseline-opti",
    "ipopt",
    "fatrop",
    "sqp",
    "sqp-exact",
    "rti",
    "rti@casadi",
    "rti-2threads",
    "rti-python",
    "rti-N80",
    "rti@casadi-N80",
    "rti-riccati",
    "rti-riccati-N80",
)
#: Every backend ``--backend`` can select: the default ones, then the variants run only on request.
ALL_BACKENDS = (*BACKENDS, "sqp-casadi-lin", "baseline-inline", *HPIPM_VARIANTS)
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
    method, which sets its own IPOPT options) or one of :data:`VARIANTS`; sqp and rti take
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
    """The NLP of ``cfg`` and its controller: the report's method for ``baseline`` (as its authors
    ran it), ``baseline-opti`` and ``baseline-inline`` (its Opti/MX form; see
    :func:`~crazympc.baselines.report_method.build_report_method`), else the configured backend in an
    :class:`~crazympc.controller.NmpcController`."""
    variant = VARIANTS.get(backend, Variant(backend))
    dyn = runner.build_dynamics(cfg)
    ocp = runner.build_ocp(cfg, dyn)
    nlp = runner.build_transcription(cfg).transcribe(ocp)
    if variant.backend == "baseline":
        return nlp, build_report_method(nlp, variant.report_form, inline=variant.inline)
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
    """Run the benchmark, case by case; ``on_row`` receives each finished row (to print or save as
    it goes; the rows of a case finish together, since its backends run interleaved).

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
        for row in _measure_case(case, backends, quick, repeats, loops, config_file, tuple(overrides)):
            row.results["case_name"] = case.name
            rows.append(row)
            if on_row is not None:
                on_row(row)
    _ratios(rows)
    return rows


@dataclass
class _Live:
    """A built row being measured: its configuration, NLP, controller and what was measured so far."""

    cfg: Any
    nlp: Nlp
    ctrl: Any
    x0: np.ndarray
    x_ref: np.ndarray
    open_loop: list[float] = field(default_factory=list)
    runs: list[ClosedLoopResult] = field(default_factory=list)
    split: StepSplit = field(default_factory=lambda: StepSplit())
    authors_times: list[float] = field(default_factory=list)
    cpu: list[list[float]] = field(default_factory=list)  # per run: each step's CPU time after the first, s


class _CpuTimed:
    """A controller whose steps' CPU time (of the calling thread: what a load on the machine does not
    add, unlike wall time) is recorded in ``cpu``; everything else is the controller's."""

    def __init__(self, inner: Any):
        self.inner, self.cpu = inner, []

    def step(self, *args: Any, **kw: Any) -> Any:
        t = time.thread_time()
        out = self.inner.step(*args, **kw)
        self.cpu.append(time.thread_time() - t)
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def _measure_case(
    case: BenchCase,
    backends: tuple[str, ...],
    quick: bool,
    repeats: int,
    loops: int,
    config_file: Path | None,
    overrides: tuple[str, ...],
) -> list[BenchRow]:
    """Every backend of one case, interleaved: all are built first; then each open-loop repeat
    times every backend once (A B C, A B C, ...), and so does each closed-loop repeat, so that a
    load drifting during the case moves the baseline and the backends alike. A backend that fails
    (a :class:`~crazympc.errors.CrazyMpcError`) gets an ``error`` row and leaves the rotation."""
    rows = {b: BenchRow(case.label, b) for b in backends}
    live: dict[str, _Live] = {}

    def attempt(backend: str, action: Callable[[], None]) -> None:
        try:
            action()
        except CrazyMpcError as exc:
            rows[backend].results = {"error": str(exc)}
            live.pop(backend, None)

    with ExitStack() as stack:
        for b in backends:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="crazympc-bench-")))
            attempt(b, lambda b=b, tmp=tmp: live.__setitem__(b, _build_row(case, b, tmp, config_file, overrides, rows)))
        for _ in range(repeats + 1):  # the first is a warm-up
            for b in list(live):
                attempt(b, lambda b=b: live[b].open_loop.append(_open_loop_once(live[b])))
        max_time = case.quick_max_time if quick else case.max_time
        for _ in range(loops):  # the same run repeated, interleaved; per-step times pooled over repeats
            for b in list(live):
                if (VARIANTS.get(b, Variant(b)).backend, case.method) not in SKIP_CLOSED_LOOP:
                    attempt(b, lambda b=b: _closed_loop_once(live[b], max_time))
        for b, run in live.items():
            rows[b].results.update(_results(run, (VARIANTS.get(b, Variant(b)).backend, case.method)))
    return list(rows.values())


def _build_row(
    case: BenchCase, backend: str, tmp: Path, config_file: Path | None, overrides: tuple[str, ...], rows
) -> _Live:
    cfg = bench_config(case, backend, tmp, config_file, overrides)
    out, nlp, ctrl = _builds(cfg, backend)
    rows[backend].results = out
    x0, x_ref = runner.task_states(cfg)
    return _Live(cfg, nlp, ctrl, x0, x_ref)


def _open_loop_once(run: _Live) -> float:
    """One solve of the first set-point problem from a cold guess, s."""
    run.ctrl.reset()
    t = time.perf_counter()
    run.ctrl.step(run.x0, run.x_ref)
    return time.perf_counter() - t


def _closed_loop_once(run: _Live, max_time: float) -> None:
    run.ctrl.reset()
    timed = _CpuTimed(run.ctrl)
    run.runs.append(_closed_loop(run.cfg, run.nlp, timed, run.x0, run.x_ref, max_time, run.split))
    run.cpu.append(timed.cpu[1:])
    run.authors_times.extend(getattr(run.ctrl, "authors_times", [])[1:])  # the report's timing, cold step apart


def _results(run: _Live, skip_key: tuple[str, Method]) -> dict[str, Any]:
    """A row's measurements, with the per-repeat values the speed-up ratios pair up."""
    out: dict[str, Any] = {"open_loop_ms": _stats(run.open_loop[1:])}
    per_repeat: dict[str, list[float | None]] = {"open_loop_ms": [1e3 * t for t in run.open_loop[1:]]}
    if skip_key in SKIP_CLOSED_LOOP:
        out["closed_loop"] = "skipped: the solver does not converge on this NLP"
        per_repeat["step_total_ms"] = []
    else:
        out.update(_loop_results(run.runs, run.nlp, run.ctrl))
        per_repeat["step_total_ms"] = [_run_step_median(r) for r in run.runs]
        out["step_cpu_ms"] = _stats([t for c in run.cpu for t in c])
        per_repeat["step_cpu_ms"] = [float(1e3 * np.median(c)) if c else None for c in run.cpu]
        qp = _qp_of(run.ctrl)
        out["split"] = run.split.as_dict() if qp is not None else None
        out["split_ms"] = run.split.medians() if qp is not None else None
        out["authors_time_ms"] = _stats(run.authors_times) if hasattr(run.ctrl, "authors_times") else None
    out["per_repeat"] = per_repeat
    return out


def _run_step_median(run: ClosedLoopResult) -> float | None:
    """Median step time (latency + preparation) of one run's steps after the first, ms."""
    steps = np.add(run.t_wall[1:], run.t_prepare[1:])
    return float(1e3 * np.median(steps)) if len(steps) else None


def _builds(cfg, backend: str) -> tuple[dict[str, Any], Nlp, Any]:
    """Build twice (cold cache, then cached); the build facts of the row and the second build. The
    cold build also derives IPOPT's functions afresh (none kept from an earlier build in this run)."""
    calls = COMPILER_CALLS["count"]
    clear_derivatives()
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
            "N": nlp.N,
            "hpipm": qp.hpipm.describe() if qp is not None else None,
            "hpipm_build": build_label(ctrl),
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
    the glue's feedback calls (step, bound check and correction; the C core: also the shift);
    ``python``: the step's time minus every call into the glue (the C core: minus its one call's
    own time, i.e. Python, ctypes and the solution object). The four add up to ``step``."""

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
        # the report's method: measured states clipped onto the box before x0_hat, all loops:
        "x0_projections": getattr(ctrl, "x0_projections", None),
    }


def _ratios(rows: list[BenchRow]) -> None:
    """Each row's speed-ups from the per-repeat pairs of its case: repeat i of the reference divided
    by repeat i of the row (the two ran one after the other), as ``{"per_pair", "min", "median",
    "max"}``; ``speedup_*`` against :data:`REFERENCE` (the report's method as its authors ran it),
    ``speedup_*_vs_opti`` against :data:`OPTI_REFERENCE` (its Opti form). ``None`` without the
    reference in the run."""
    for r in rows:
        case = [x for x in rows if x.case == r.case]
        for ref_name, suffix in ((REFERENCE, ""), (OPTI_REFERENCE, "_vs_opti")):
            ref = next((x.results for x in case if x.backend == ref_name), None)
            for key in ("step_total", "open_loop"):
                r.results[f"speedup_{key}{suffix}"] = pair_ratios(ref, r.results, f"{key}_ms")


def pair_ratios(
    reference: dict[str, Any] | None, row: dict[str, Any], key: str, inverse: bool = False
) -> dict[str, Any] | None:
    """``reference``'s repeat i over ``row``'s repeat i of ``per_repeat[key]`` (``inverse``: the
    row's over the reference's), for every repeat both measured; their min, median and max.
    ``None`` when no pair exists."""
    a = ((reference or {}).get("per_repeat") or {}).get(key) or []
    b = (row.get("per_repeat") or {}).get(key) or []
    pairs = [float(y / x if inverse else x / y) for x, y in zip(a, b, strict=False) if x and y]
    if not pairs:
        return None
    return {"per_pair": pairs, "min": min(pairs), "median": float(np.median(pairs)), "max": max(pairs)}
