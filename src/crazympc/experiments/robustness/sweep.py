"""``crazympc robustness``: the Monte-Carlo sweep, every trial of every controller into one folder.

Trials run on a local process pool (each worker builds every controller once and resets it between
trials) or on a Dask cluster; every finished trial is appended to ``trials.jsonl`` (flushed and
fsynced), so an interrupted sweep keeps every finished trial and ``resume`` skips them. When all have
run, the sweep's report is written (:mod:`crazympc.experiments.robustness.report`), and a sweep inside
a study folder (``DIR/robustness``) refreshes that study's report too.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict
from enum import StrEnum
from pathlib import Path
from typing import Any

from crazympc.crazyflie.profile import find_profile, plant_overrides
from crazympc.errors import ConfigError
from crazympc.experiments.robustness.grid import (
    DEFAULT_GRID_CONTROLLERS,
    GRID_CONTROLLERS,
    HELD_RULE,
    INERTIA_SCALES,
    MASS_SCALES,
    MOTOR_TAUS,
    THRUST_SCALES,
    grid_trials,
    run_grid_trial,
    write_grid_report,
)
from crazympc.experiments.robustness.report import write_robustness_report
from crazympc.experiments.robustness.trials import (
    CONTROLLERS,
    GUST_STD_MAX,
    GUST_TAU,
    INERTIA_SPREAD,
    LATENCY,
    MASS_SPREAD,
    MOTOR_TAU,
    PREDICTION,
    REPORT_TRIALS,
    THRUST_SPREAD,
    TRIALS_LOG,
    done_ids,
    draw_trials,
    read_trials,
    run_trial,
)
from crazympc.experiments.study.plan import StudyPlan
from crazympc.experiments.study.report import write_report
from crazympc.params import load_params
from crazympc.records import jsonable, prepare_out_dir, provenance, write_atomic
from crazympc.sim.realism import CRAZYFLIE_LINEAR_DRAG as TYPICAL_DRAG


class Executor(StrEnum):
    """Where the trials run: a local process pool or a Dask cluster."""

    LOCAL = "local"
    DASK = "dask"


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
    vehicle: str | Path | None = None,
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
        vehicle: A vehicle profile (name in the profile folder or path): every trial's plant is that
            vehicle (its thrust scale, motor lag, inertia scale and drag,
            :func:`crazympc.crazyflie.profile.plant_overrides`) instead of a drawn one.

    Raises:
        ConfigError: bad arguments, an unwritable ``out``, results there without ``resume``, or
            the ``dask`` executor without dask installed.
    """
    out_dir, which = _open(out, executor, workers)
    profile_plant = _vehicle_plant(vehicle)
    specs = draw_trials(trials, controllers, seed, report_trials, profile_plant)
    done = _finished(out_dir, resume)
    meta = _sweep_meta(trials, report_trials, controllers, seed, which, workers)
    if vehicle is not None:
        meta["vehicle"] = {"profile": str(vehicle), "plant": list(profile_plant)}
    write_atomic(out_dir / "sweep.json", json.dumps(jsonable(meta), indent=2) + "\n")
    _fly([s for s in specs if s.id not in done], out_dir / TRIALS_LOG, which, workers, scheduler, on_trial)
    write_robustness_report(out_dir)
    _refresh_study_report(out_dir.parent)
    return read_trials(out_dir)


def _vehicle_plant(vehicle: str | Path | None) -> tuple[str, ...]:
    """The plant settings of a vehicle profile for the sweep's model (the controllers' parameter set).

    Raises:
        ConfigError: no such profile, or an invalid one.
    """
    if vehicle is None:
        return ()
    profile = find_profile(profile=vehicle, required=True)
    if profile is None:  # find_profile raises first
        raise ConfigError(f"no vehicle profile {str(vehicle)!r}")
    params = load_params(CONTROLLERS["nmpc-dms"].config().params.set)
    return plant_overrides(profile, params)


def _open(out: str | Path, executor: Executor | str, workers: int) -> tuple[Path, Executor]:
    """A sweep's output folder (made) and executor, the arguments checked."""
    out_dir = prepare_out_dir(out)
    which = Executor(executor) if executor in tuple(Executor) else None
    if which is None:
        raise ConfigError(f"--executor must be one of {[e.value for e in Executor]}, got {executor!r}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    return out_dir, which


def _finished(out_dir: Path, resume: bool) -> set[str]:
    """The ids of the trials already in ``out_dir`` (an error unless resuming)."""
    done = done_ids(out_dir / TRIALS_LOG)
    if done and not resume:
        raise ConfigError(
            f"{str(out_dir)!r} already holds {len(done)} trials: pass --resume to continue, or choose another --out"
        )
    return done


def _sweep_meta(
    trials: int, report_trials: int | None, controllers: Iterable[str], seed: int, which: Executor, workers: int
) -> dict[str, Any]:
    """The sweep's ``sweep.json``: its arguments, the randomisation, the NMPC's options, provenance."""
    return {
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


def run_grid_sweep(
    out: str | Path,
    controllers: Iterable[str] = DEFAULT_GRID_CONTROLLERS,
    workers: int = 2,
    executor: Executor | str = Executor.LOCAL,
    scheduler: str | None = None,
    resume: bool = False,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Fly every vehicle of the grid (:mod:`crazympc.experiments.robustness.grid`) with every
    controller into ``out`` (``trials.jsonl``, ``grid.csv``, ``grid_summary.csv``, ``grid.md``, the
    figure), resumable as the Monte-Carlo sweep.

    Raises:
        ConfigError: bad arguments, an unwritable ``out``, results there without ``resume``.
    """
    out_dir, which = _open(out, executor, workers)
    names = list(controllers)
    specs = grid_trials(names)
    done = _finished(out_dir, resume)
    meta = {
        "grid": {
            "motor_tau_s": list(MOTOR_TAUS),
            "thrust_scale": list(THRUST_SCALES),
            "mass_scale": list(MASS_SCALES),
            "inertia_scale": list(INERTIA_SCALES),
        },
        "held": HELD_RULE,
        "controllers": {n: jsonable(asdict(GRID_CONTROLLERS[n])) for n in names},
        "provenance": provenance(),
    }
    todo = [s for s in specs if s.id not in done]
    _keep_first_provenance(out_dir / "sweep.json", meta, resumed=bool(done), flying=bool(todo))
    write_atomic(out_dir / "sweep.json", json.dumps(jsonable(meta), indent=2) + "\n")
    _fly(todo, out_dir / TRIALS_LOG, which, workers, scheduler, on_trial, run_grid_trial)
    trials = read_trials(out_dir)
    write_grid_report(out_dir, trials)
    return trials


def _keep_first_provenance(path: Path, meta: dict[str, Any], resumed: bool, flying: bool) -> None:
    """On a resumed sweep, the provenance stays the one of the run that flew the first trials (the
    date a table shows); this run's goes into ``resumed`` when it flies trials too."""
    if not resumed or not path.exists():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    first = old.get("provenance")
    if not isinstance(first, dict):
        return
    later = list(old.get("resumed") or [])
    if flying:
        later.append(meta["provenance"])
    meta["provenance"] = first
    if later:
        meta["resumed"] = later


def _fly(
    todo: list[Any],
    log: Path,
    which: Executor,
    workers: int,
    scheduler: str | None,
    on_trial: Callable[[dict[str, Any]], None] | None,
    fly: Callable[[Any], dict[str, Any]] = run_trial,
) -> None:
    """Run ``todo`` on ``which`` with ``fly`` (one trial -> its record), appending every finished
    trial to ``log`` (flushed and fsynced)."""
    with log.open("a", encoding="utf-8") as fh:

        def record(rec: dict[str, Any]) -> None:
            fh.write(json.dumps(jsonable(rec)) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            if on_trial is not None:
                on_trial(rec)

        if which is Executor.LOCAL:
            _run_local(todo, workers, record, fly)
        else:
            _run_dask(todo, workers, scheduler, record, fly)


def _refresh_study_report(study_dir: Path) -> None:
    """A sweep written into a study folder (``DIR/robustness``) joins that study's report."""
    if not (study_dir / "study.json").is_file():
        return
    plan = json.loads((study_dir / "study.json").read_text(encoding="utf-8")).get("plan", {})
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in plan.items()}
    try:
        write_report(study_dir, StudyPlan(**fields))
    except (TypeError, ValueError, OSError):
        pass  # a study folder of another version: the sweep's own report stands


def _run_local(todo: list[Any], workers: int, record: Callable[[dict[str, Any]], None], fly=run_trial) -> None:
    if workers == 1:
        for t in todo:
            record(fly(t))
        return
    # Trials of one controller go to the same worker when possible (it builds each controller once).
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending = {pool.submit(fly, t) for t in todo[: 2 * workers]}
        queue = list(todo[2 * workers :])
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                record(f.result())
                if queue:
                    pending.add(pool.submit(fly, queue.pop(0)))


def _run_dask(todo: list[Any], workers: int, scheduler: str | None, record, fly=run_trial) -> None:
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
        futures = client.map(fly, todo, pure=False)
        for fut in as_completed(futures):
            record(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
