"""``crazympc robustness``: Monte-Carlo trials of every controller on randomised, realistic plants.

A *trial* is one set-point flight, (0, 0, 0) -> (-0.5, 0.5, 0.5), reached within 0.05 m and then held
for ``hold_time``, by one controller on one plant drawn from the trial's seed:

* mass x U(1 - 0.15, 1 + 0.15), inertia x U(0.8, 1.2), thrust coefficient x U(0.9, 1.1) (the plant's,
  against the controller's nominal model);
* first-order motor lag 0.1 s, actuation latency 10 ms, linear drag (model.md), gusts: filtered noise
  with a per-axis standard deviation drawn from U(0, 0.25) m/s (peaks up to about 0.5 m/s), time
  constant 0.5 s, seeded.

A trial *succeeds* when the vehicle reached the tolerance, stayed within it for the hold time, never
left the box by more than the abort margin, and nothing raised. The controllers: the NMPC in the
default (robust) configuration for both transcriptions — soft state constraints, the real-time
iteration, the lag-aware and offset-free prediction and delay compensation of
:mod:`crazympc.estimation` — the report's own configuration as it is, and the two baselines.

Trials run on a local process pool (each worker builds every controller once and resets it between
trials) or on a Dask cluster; every finished trial is appended to ``trials.jsonl`` (flushed and
fsynced), so an interrupted sweep keeps every finished trial and ``resume`` skips them. A trial is
reproducible bit for bit from its seed: :func:`run_trial` is a pure function of the spec.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.config import RunConfig, load_config
from crazympc.errors import ConfigError
from crazympc.records import jsonable, prepare_out_dir, provenance, write_atomic
from crazympc.sim.realism import CRAZYFLIE_LINEAR_DRAG as TYPICAL_DRAG

#: The randomisation of the issue's robustness criterion.
MASS_SPREAD = 0.15
INERTIA_SPREAD = 0.20
THRUST_SPREAD = 0.10
MOTOR_TAU = 0.1  # s
LATENCY = 0.01  # s
GUST_STD_MAX = 0.25  # m/s per axis (about 0.5 m/s peaks)
GUST_TAU = 0.5  # s
HOLD_TIME = 1.0  # s
MAX_TIME = 6.0  # s

#: The default NMPC of the sweep: the ``default`` preset (the fair grid, the report's collocation
#: weights for both methods, soft state constraints, the real-time iteration, condensed collocation for
#: dc) with the prediction options for the criterion's known motor lag and latency. Measured: with the
#: body-rate weights 0.1 (the report's DMS weights) the Gauss-Legendre collocation controller falls
#: into a body-rate limit cycle against the lagging motors in 23 of 200 trials (multiple shooting in
#: none); with weight 1, 21 of those 23 settle.
PREDICTION = (
    f"prediction.motor_tau={MOTOR_TAU}",
    "prediction.offset_free=true",
    f"prediction.delay={LATENCY}",
)


class Executor(StrEnum):
    LOCAL = "local"
    DASK = "dask"


@dataclass(frozen=True)
class ControllerSpec:
    """A controller of the sweep: an NMPC configuration or a baseline."""

    name: str
    method: str
    preset: str
    overrides: tuple[str, ...] = ()
    baseline: str | None = None

    def config(self, plant: tuple[str, ...] = ()) -> RunConfig:
        task = (f"task.hold_time={HOLD_TIME}", f"task.max_time={MAX_TIME}")
        return load_config(self.method, "setpoint", self.preset, overrides=[*self.overrides, *task, *plant])


CONTROLLERS: dict[str, ControllerSpec] = {
    c.name: c
    for c in (
        ControllerSpec("nmpc-dms", "dms", "default", PREDICTION),
        ControllerSpec("nmpc-dc", "dc", "default", PREDICTION),
        ControllerSpec("report-dms", "dms", "paper"),
        ControllerSpec("report-dc", "dc", "paper"),
        ControllerSpec("pid", "dms", "fair", baseline="pid"),
        ControllerSpec("lmpc", "dms", "fair", ("ocp.soft=true",), baseline="lmpc"),
    )
}


@dataclass(frozen=True)
class TrialSpec:
    """One trial: a controller and the plant drawn from ``seed``."""

    index: int
    controller: str
    seed: int
    mass_scale: float
    inertia_scale: float
    thrust_scale: float
    gust_std: tuple[float, float, float]

    @property
    def id(self) -> str:
        return f"{self.controller}#{self.index}"

    def plant_overrides(self) -> tuple[str, ...]:
        g = ", ".join(f"{v!r}" for v in self.gust_std)
        d = ", ".join(f"{v!r}" for v in TYPICAL_DRAG)
        return (
            f"plant.mass_scale={self.mass_scale!r}",
            f"plant.inertia_scale={self.inertia_scale!r}",
            f"plant.thrust_scale={self.thrust_scale!r}",
            f"plant.motor_tau={MOTOR_TAU!r}",
            f"plant.latency={LATENCY!r}",
            f"plant.drag=[{d}]",
            f"plant.gust_std=[{g}]",
            f"plant.gust_tau={GUST_TAU!r}",
            f"plant.seed={self.seed}",
        )


#: The report's configurations fly at h = 0.01 s with IPOPT, whose failing solves take up to about
#: 1 s each (step time p95 0.92 s, about 35 s per report-dms trial, measured): by default they get
#: the first ``REPORT_TRIALS`` plants of the draw (the same plants).
REPORT_TRIALS = 30


def draw_trials(
    n: int, controllers: Iterable[str], seed: int = 0, report_trials: int | None = REPORT_TRIALS
) -> list[TrialSpec]:
    """``n`` randomised plants (the same for every controller, the report's configurations the
    first ``report_trials`` of them; None: all), seeded by ``seed``.

    Raises:
        ConfigError: an unknown controller or n < 1.
    """
    names = list(controllers)
    unknown = sorted(set(names) - set(CONTROLLERS))
    if unknown:
        raise ConfigError(f"unknown controller(s) {unknown}; allowed: {sorted(CONTROLLERS)}")
    if n < 1:
        raise ConfigError(f"--trials must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    plants = []
    for i in range(n):
        u = rng.uniform(-1.0, 1.0, 3)
        plants.append(
            (
                i,
                int(rng.integers(2**31 - 1)),
                float(1.0 + MASS_SPREAD * u[0]),
                float(1.0 + INERTIA_SPREAD * u[1]),
                float(1.0 + THRUST_SPREAD * u[2]),
                tuple(float(v) for v in rng.uniform(0.0, GUST_STD_MAX, 3)),
            )
        )
    out = []
    for name in names:
        limit = report_trials if name.startswith("report-") and report_trials is not None else n
        out += [TrialSpec(i, name, s, m, j, t, g) for (i, s, m, j, t, g) in plants[:limit]]
    return out


# ---- one trial (pure: a function of its spec) -------------------------------------------------------

_CACHE: dict[str, Any] = {}


def _controller(spec: ControllerSpec, cfg: RunConfig):
    """The controller of ``spec`` and its OCP's state box, built once per process (the controller is
    reset before each trial; the plant is what changes between trials)."""
    cached = _CACHE.get(spec.name)
    if cached is None:
        ocp = runner.build_ocp(cfg, runner.build_dynamics(cfg))
        if spec.baseline is not None:
            from crazympc.baselines.run import build_baseline

            ctrl, _ = build_baseline(cfg, spec.baseline)
        else:
            ctrl = runner.build_controller(cfg, runner.build_transcription(cfg).transcribe(ocp))
        cached = _CACHE[spec.name] = (ctrl, (ocp.x_min, ocp.x_max))
    cached[0].reset()
    return cached


def run_trial(trial: TrialSpec) -> dict[str, Any]:
    """Fly one trial; the record of what happened (never raises: an exception is a failed trial)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"id": trial.id, "spec": jsonable(asdict(trial)), "error": None}
    try:
        spec = CONTROLLERS[trial.controller]
        cfg = spec.config(trial.plant_overrides())
        ctrl, box = _controller(spec, cfg)
        loop = runner.run_task(cfg, ctrl, runner.build_plant(cfg), box)
        dev = np.asarray(loop.deviation)
        k = loop.steps_to_converge
        held = loop.stopped == "reached and held"  # within tolerance for the whole hold, unbroken
        left = loop.stopped.startswith("left the box")
        ms = loop.step_ms()
        steady = ms[1:] if len(ms) > 1 else ms
        out.update(
            {
                "success": bool(held and not left and np.isfinite(dev).all()),
                "reached": k is not None,
                "held": bool(held),
                "left_box": bool(left),
                "stopped": loop.stopped,
                "time_to_reach_s": None if k is None else k * loop.h,
                "rmse_m": float(np.sqrt(np.mean(dev**2))),
                "hold_max_m": None if k is None else float(dev[k:].max()),
                "failures": loop.failures,
                "steps": loop.steps,
                "step_ms_median": float(np.median(steady)) if len(steady) else None,
                "step_ms_p95": float(np.percentile(steady, 95)) if len(steady) else None,
                "step_ms": [round(float(v), 4) for v in steady],
            }
        )
    except Exception as exc:  # a trial that raises is a failed trial, with its reason
        out.update(
            {"success": False, "error": f"{type(exc).__name__}: {exc}"[:500], "trace": traceback.format_exc()[-2000:]}
        )
    out["elapsed_s"] = time.perf_counter() - t0
    return out


# ---- the sweep ---------------------------------------------------------------------------------------


def _done_ids(path: Path) -> set[str]:
    ids = set()
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                ids.add(json.loads(line)["id"])
            except (ValueError, KeyError, TypeError):
                continue  # a torn last line of an interrupted run
    return ids


def read_trials(out: Path) -> list[dict[str, Any]]:
    """Every trial record of a sweep folder (a torn last line is skipped)."""
    recs = []
    path = out / "trials.jsonl"
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                recs.append(json.loads(line))
            except ValueError:
                continue
    return recs


def run_sweep(
    out: str | Path,
    trials: int = 200,
    controllers: Iterable[str] = tuple(CONTROLLERS),
    workers: int = 2,
    executor: Executor | str = Executor.LOCAL,
    scheduler: str | None = None,
    seed: int = 0,
    resume: bool = False,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
    report_trials: int | None = REPORT_TRIALS,
) -> list[dict[str, Any]]:
    """Run the Monte-Carlo sweep into ``out`` (``trials.jsonl``, ``summary.csv``, figures, report).

    Args:
        out: Output folder.
        trials: Plants drawn (each flown by every controller).
        controllers: Names from :data:`CONTROLLERS`.
        workers: Local processes (``local``) or, for ``dask`` without ``scheduler``, the workers of
            a ``LocalCluster``.
        executor: ``local`` (a process pool) or ``dask`` (``dask.distributed``; the ``dask`` extra).
        scheduler: Address of a running Dask scheduler (``tcp://host:8786``).
        seed: Seed of the plant draws.
        resume: Keep the trials already in ``out`` and run the rest.
        on_trial: Called with every finished trial record.
        report_trials: Plants flown by the report's configurations (None: all ``trials``).

    Raises:
        ConfigError: bad arguments, an unwritable ``out``, results there without ``resume``, or
            the ``dask`` executor without dask installed.
    """
    out_dir = prepare_out_dir(out)
    which = Executor(executor) if executor in tuple(Executor) else None
    if which is None:
        raise ConfigError(f"--executor must be one of {[e.value for e in Executor]}, got {executor!r}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    specs = draw_trials(trials, controllers, seed, report_trials)
    log = out_dir / "trials.jsonl"
    done = _done_ids(log)
    if done and not resume:
        raise ConfigError(
            f"{str(out_dir)!r} already holds {len(done)} trials: pass --resume to continue, or choose another --out"
        )
    meta = {
        "trials": trials,
        "report_trials": report_trials,
        "controllers": list(controllers),
        "seed": seed,
        "executor": which.value,
        "workers": workers,
        "randomisation": {
            "mass_spread": MASS_SPREAD,
            "inertia_spread": INERTIA_SPREAD,
            "thrust_spread": THRUST_SPREAD,
            "motor_tau_s": MOTOR_TAU,
            "latency_s": LATENCY,
            "gust_std_max_m_s": GUST_STD_MAX,
            "gust_tau_s": GUST_TAU,
            "drag_N_per_m_s": list(TYPICAL_DRAG),
        },
        "nmpc": {"preset": "default", "overrides": list(PREDICTION)},
        "provenance": provenance(),
    }
    write_atomic(out_dir / "sweep.json", json.dumps(jsonable(meta), indent=2) + "\n")
    todo = [s for s in specs if s.id not in done]
    with log.open("a", encoding="utf-8") as fh:

        def record(rec: dict[str, Any]) -> None:
            fh.write(json.dumps(jsonable(rec)) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            if on_trial is not None:
                on_trial(rec)

        if which is Executor.LOCAL:
            _run_local(todo, workers, record)
        else:
            _run_dask(todo, workers, scheduler, record)
    from crazympc.experiments.robustness_report import write_robustness_report

    write_robustness_report(out_dir)
    _refresh_study_report(out_dir.parent)
    return read_trials(out_dir)


def _refresh_study_report(study_dir: Path) -> None:
    """A sweep written into a study folder (``DIR/robustness``) joins that study's report."""
    if not (study_dir / "study.json").is_file():
        return
    from crazympc.experiments.study import StudyPlan
    from crazympc.experiments.study_report import write_report

    plan = json.loads((study_dir / "study.json").read_text(encoding="utf-8")).get("plan", {})
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in plan.items()}
    try:
        write_report(study_dir, StudyPlan(**fields))
    except (TypeError, ValueError, OSError):
        pass  # a study folder of another version: the sweep's own report stands


def _run_local(todo: list[TrialSpec], workers: int, record: Callable[[dict[str, Any]], None]) -> None:
    if workers == 1:
        for t in todo:
            record(run_trial(t))
        return
    # Trials of one controller go to the same worker when possible (it builds each controller once).
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending = {pool.submit(run_trial, t) for t in todo[: 2 * workers]}
        queue = list(todo[2 * workers :])
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                record(f.result())
                if queue:
                    pending.add(pool.submit(run_trial, queue.pop(0)))


def _run_dask(todo: list[TrialSpec], workers: int, scheduler: str | None, record) -> None:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ConfigError("the dask executor needs dask.distributed: pip install 'crazympc[dask]'") from None
    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout=10)
    except OSError as exc:
        raise ConfigError(f"cannot reach the Dask scheduler {scheduler!r}: {exc}") from None
    try:
        futures = client.map(run_trial, todo, pure=False)
        for fut in as_completed(futures):
            record(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
