"""``crazympc bench``: every solver backend against the report's own method, in one process.

For each case (a transcription and grid of the set-point task) and each backend, it measures:

* build: the time to transcribe and build the solver, with generated code compiled into an empty
  cache folder (cold compile), then again from that cache (cached start);
* open loop: the solve of the first set-point problem from a cold guess, repeated, median;
* closed loop: the set-point run from rest; per-step latency (Python wall time until the input is
  known), the solver's own time, the preparation time of the real-time iteration, iterations,
  failed solves, steps to reach 0.05 m, the largest bound/constraint violation of an applied
  solution, and whether the plant stayed in the box. The first (cold) step is reported apart.

Speed-up ratios divide the report baseline's median by each backend's, both measured in this run.
"""

from __future__ import annotations

import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.baselines.report_method import ReportBaseline
from crazympc.config import Method, load_config
from crazympc.errors import CrazyMpcError
from crazympc.sim.closed_loop import LoopOptions, run_closed_loop
from crazympc.solvers.codegen import COMPILER_CALLS


@dataclass(frozen=True)
class BenchCase:
    """One transcription and grid of the set-point task."""

    label: str
    method: Method
    preset: str
    max_time: float
    quick_max_time: float
    overrides: tuple[str, ...] = ()


CASES = (
    BenchCase("dms N=20 h=0.01 (paper)", Method.DMS, "paper", 1.0, 0.3),
    BenchCase("dms N=20 h=0.05 (fair)", Method.DMS, "fair", 2.0, 1.5),
    BenchCase("dc GL2 N=20 h=0.05", Method.DC, "paper", 2.0, 1.5),
)
#: Benchmarked variants of the backends beside the backends themselves (``sqp`` and ``rti`` take
#: the configuration's defaults: Gauss-Newton, one thread, ``solver.hpipm = auto``, i.e. acados'
#: vectorised HPIPM when ``crazympc hpipm fetch`` installed it, else CasADi's).
VARIANTS = {
    "sqp-exact": ("sqp", ["solver.hessian='exact'"]),  # multiple shooting and condensed collocation
    "rti@casadi": ("rti", ["solver.hpipm='casadi'"]),  # the portable HPIPM build
    "rti-2threads": ("rti", ["solver.prepare_threads=2"]),  # the stage evaluations on two threads
}
BACKENDS = ("baseline", "ipopt", "fatrop", "sqp", "sqp-exact", "rti", "rti@casadi", "rti-2threads")
#: (backend, method) pairs whose closed loop is skipped (open-loop solves still measured). Empty
#: since FATROP solves multiple shooting in the lifted form (solvers/fatrop.py).
SKIP_CLOSED_LOOP: set[tuple[str, Method]] = set()


@dataclass
class BenchRow:
    case: str
    backend: str
    results: dict[str, Any] = field(default_factory=dict)


def _stats(values: list[float]) -> dict[str, float | None]:
    a = 1e3 * np.asarray(values, dtype=float)
    if not len(a):
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


def backend_overrides(method: Method, backend: str) -> list[str]:
    """The ``--set`` overrides that select ``backend``: a backend, ``baseline`` (the report's
    method, which keeps the IPOPT settings) or one of :data:`VARIANTS`; sqp and rti take
    collocation in its condensed form."""
    name, extra = VARIANTS.get(backend, (backend, []))
    over = [] if name == "baseline" else [f"solver.backend={name}", *extra]
    if name in ("sqp", "rti") and method is Method.DC:
        over.append("transcription.condensed=true")
    return over


def _config(case: BenchCase, backend: str, cache: Path):
    over = [*case.overrides, f"solver.cache_dir='{cache}'", *backend_overrides(case.method, backend)]
    return load_config(case.method, "setpoint", case.preset, overrides=over)


def build_for_backend(cfg, backend: str):
    """The NLP of ``cfg`` and its controller: the report's Opti/MX/IPOPT method for ``baseline``,
    else the configured backend in an :class:`~crazympc.controller.NmpcController`."""
    dyn = runner.build_dynamics(cfg)
    ocp = runner.build_ocp(cfg, dyn)
    nlp = runner.build_transcription(cfg).transcribe(ocp)
    ctrl = ReportBaseline(nlp, cfg.transcription.degree, cfg.transcription.scheme) if backend == "baseline" else None
    return nlp, ctrl or runner.build_controller(cfg, nlp)


def run_bench(
    quick: bool = False,
    repeats: int = 5,
    loops: int = 3,
    cases: tuple[BenchCase, ...] = CASES,
    backends: tuple[str, ...] = BACKENDS,
    on_row: Callable[[BenchRow], None] | None = None,
) -> list[BenchRow]:
    """Run the benchmark; ``on_row`` receives each finished row (to print or save as it goes)."""
    rows = []
    for case in cases:
        for backend in backends:
            row = BenchRow(case.label, backend)
            try:
                row.results = _measure(case, backend, quick, repeats, loops)
            except CrazyMpcError as exc:
                row.results = {"error": str(exc)}
            rows.append(row)
            if on_row is not None:
                on_row(row)
    _ratios(rows)
    return rows


def _measure(case: BenchCase, backend: str, quick: bool, repeats: int, loops: int = 1) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="crazympc-bench-") as tmp:
        cache = Path(tmp)
        cfg = _config(case, backend, cache)
        calls = COMPILER_CALLS["count"]
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            nlp, ctrl = build_for_backend(cfg, backend)
        cold_build = time.perf_counter() - t0
        cold_calls, calls = COMPILER_CALLS["count"] - calls, COMPILER_CALLS["count"]
        t0 = time.perf_counter()
        nlp, ctrl = build_for_backend(cfg, backend)  # the same problem again: served from the cache
        cached_build = time.perf_counter() - t0
        cached_calls = COMPILER_CALLS["count"] - calls
        x0, x_ref = runner.task_states(cfg)
        open_loop = []
        for _ in range(repeats + 1):  # the first is a warm-up
            ctrl.reset()
            t = time.perf_counter()
            ctrl.step(x0, x_ref)
            open_loop.append(time.perf_counter() - t)
        qp = getattr(getattr(ctrl, "solver", None), "qp", None)
        out: dict[str, Any] = {
            "transcription": nlp.description,
            "hpipm": qp.hpipm.describe() if qp is not None else None,
            "hpipm_build": f"{qp.hpipm.name} {qp.hpipm.target.removeprefix('TARGET_')}" if qp is not None else None,
            "build_cold_s": cold_build,
            "build_cached_s": cached_build,
            "compiler_calls_cold": cold_calls,
            "compiler_calls_cached": cached_calls,
            "open_loop_ms": _stats(open_loop[1:]),
        }
        if (backend, case.method) in SKIP_CLOSED_LOOP:
            out["closed_loop"] = "skipped: the solver does not converge on this NLP"
            return out
        max_time = case.quick_max_time if quick else case.max_time
        runs = []
        for _ in range(loops):  # the same run repeated: its per-step times pooled over the repeats
            ctrl.reset()
            runs.append(
                run_closed_loop(
                    ctrl,
                    runner.build_plant(cfg),
                    x0,
                    x_ref,
                    LoopOptions(tol=cfg.task.tol, max_time=max_time),
                    abort_box=(nlp.ocp.x_min, nlp.ocp.x_max),
                )
            )
        loop = runs[0]
        ok = np.asarray(loop.success, dtype=bool)
        viol = np.asarray(loop.max_violation, dtype=float)[ok]

        def pooled(name: str) -> list[float]:  # every step after the first (cold) one, of every run
            return [t for r in runs for t in list(getattr(r, name))[1:]]

        wall, prep = pooled("t_wall"), pooled("t_prepare")
        out.update(
            {
                "loops": loops,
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
                "rti_corrections": getattr(getattr(ctrl, "solver", None), "corrections", None),
                # exact-Hessian iterations taken again with the curvature weighted down, all loops:
                "gauss_newton_fallbacks": getattr(getattr(ctrl, "solver", None), "gauss_newton_fallbacks", None),
                # QPs solved again with the robust preset after the configured one failed, all loops:
                "qp_robust_retries": getattr(getattr(ctrl, "solver", None), "robust_retries", None),
            }
        )
        return out


def _ratios(rows: list[BenchRow]) -> None:
    base = {r.case: r.results for r in rows if r.backend == "baseline"}
    for r in rows:
        b = base.get(r.case, {})
        for key in ("step_total_ms", "open_loop_ms"):
            num = (b.get(key) or {}).get("median") if isinstance(b.get(key), dict) else None
            den = (r.results.get(key) or {}).get("median") if isinstance(r.results.get(key), dict) else None
            r.results[f"speedup_{key.removesuffix('_ms')}"] = num / den if num and den else None
