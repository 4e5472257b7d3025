"""The trials of ``crazympc robustness``: every controller on randomised, realistic plants.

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

A trial is reproducible bit for bit from its seed: :func:`run_trial` is a pure function of the spec.
Every finished trial is one line of the sweep's ``trials.jsonl`` (:func:`read_trials`); the sweep
that runs them is :mod:`crazympc.experiments.robustness.sweep`.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.baselines.run import build_baseline
from crazympc.config import RunConfig, load_config
from crazympc.errors import ConfigError
from crazympc.records import jsonable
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
#: dc) with the prediction options for the criterion's known motor lag and latency. The report's
#: collocation body-rate weights (1, not its DMS weights 0.1) are used for both methods: with 0.1 the
#: collocation controller fell into a body-rate limit cycle against the lagging motors, the symptom
#: the report gives for the same choice.
PREDICTION = (
    f"prediction.motor_tau={MOTOR_TAU}",
    "prediction.offset_free=true",
    f"prediction.delay={LATENCY}",
)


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
    """One trial: a controller and the plant drawn from ``seed``.

    ``vehicle``: the plant settings of a vehicle profile (``crazympc robustness --vehicle``,
    :func:`crazympc.crazyflie.profile.plant_overrides`): they replace the drawn mass, inertia and thrust
    scales, the motor lag and the drag (the gusts, the latency and the seed stay the trial's).
    """

    index: int
    controller: str
    seed: int
    mass_scale: float
    inertia_scale: float
    thrust_scale: float
    gust_std: tuple[float, float, float]
    vehicle: tuple[str, ...] = ()

    @property
    def id(self) -> str:
        return f"{self.controller}#{self.index}"

    def plant_overrides(self) -> tuple[str, ...]:
        g = ", ".join(f"{v!r}" for v in self.gust_std)
        d = ", ".join(f"{v!r}" for v in TYPICAL_DRAG)
        if self.vehicle:
            rest = (f"plant.latency={LATENCY!r}", f"plant.gust_std=[{g}]", f"plant.gust_tau={GUST_TAU!r}")
            return (
                f"plant.motor_tau={MOTOR_TAU!r}",
                f"plant.drag=[{d}]",
                *self.vehicle,
                *rest,
                f"plant.seed={self.seed}",
            )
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


#: The report's configurations fly at h = 0.01 s with IPOPT, whose failing solves are slow (up to
#: about a second each): by default they get the first ``REPORT_TRIALS`` plants of the draw (the same
#: plants).
REPORT_TRIALS = 30


def draw_trials(
    n: int,
    controllers: Iterable[str],
    seed: int = 0,
    report_trials: int | None = REPORT_TRIALS,
    vehicle: tuple[str, ...] = (),
) -> list[TrialSpec]:
    """``n`` randomised plants (the same for every controller, the report's configurations the
    first ``report_trials`` of them; None: all), seeded by ``seed``; ``vehicle``: a profile's plant
    settings that replace the drawn vehicle (:class:`TrialSpec`).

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
        out += [TrialSpec(i, name, s, m, j, t, g, tuple(vehicle)) for (i, s, m, j, t, g) in plants[:limit]]
    return out


# ---- one trial (pure: a function of its spec) -------------------------------------------------------

_CACHE: dict[str, Any] = {}


def cached_controller(name: str, cfg: RunConfig, baseline: str | None = None):
    """The controller named ``name`` (the NMPC of ``cfg``, or the ``baseline``) and its OCP's state box,
    built once per process: the controller is reset before each trial, the plant is what changes
    between trials (the sweeps of this package name their controllers apart)."""
    cached = _CACHE.get(name)
    if cached is None:
        ocp = runner.build_ocp(cfg, runner.build_dynamics(cfg))
        if baseline is not None:
            ctrl, _ = build_baseline(cfg, baseline)
        else:
            ctrl = runner.build_controller(cfg, runner.build_transcription(cfg).transcribe(ocp))
        cached = _CACHE[name] = (ctrl, (ocp.x_min, ocp.x_max))
    cached[0].reset()
    return cached


def run_trial(trial: TrialSpec) -> dict[str, Any]:
    """Fly one trial; the record of what happened (never raises: an exception is a failed trial)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"id": trial.id, "spec": jsonable(asdict(trial)), "error": None}
    try:
        spec = CONTROLLERS[trial.controller]
        cfg = spec.config(trial.plant_overrides())
        ctrl, box = cached_controller(spec.name, cfg, spec.baseline)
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


# ---- the trial log -----------------------------------------------------------------------------------

#: A sweep folder's trial records, one JSON object a line.
TRIALS_LOG = "trials.jsonl"


def done_ids(path: Path) -> set[str]:
    """The ids of the trials recorded in a trial log (a torn last line is skipped)."""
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
    path = out / TRIALS_LOG
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                recs.append(json.loads(line))
            except ValueError:
                continue
    return recs
