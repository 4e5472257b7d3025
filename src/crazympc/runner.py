"""From a :class:`~crazympc.config.RunConfig` to a finished closed-loop run.

parameters -> dynamics -> Ocp -> transcription -> Nlp -> solver -> controller -> plant -> loop.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from crazympc.config import RunConfig
from crazympc.controller import Controller, NmpcController
from crazympc.dynamics import STATE, Dynamics, euler_to_quat, hover_state
from crazympc.errors import ConfigError
from crazympc.estimation import PredictionOptions, PredictiveController
from crazympc.ocp import Ocp, SoftConstraints
from crazympc.params import load_params
from crazympc.references import PathKind, Reference, feasibility
from crazympc.setpoint import ThrustMap
from crazympc.sim.closed_loop import ClosedLoopResult, LoopOptions, run_closed_loop
from crazympc.sim.plant import Plant, PlantKind
from crazympc.sim.prediction import PredictionPlant
from crazympc.solvers import make_solver
from crazympc.transcription import Nlp, Transcription


def build_dynamics(cfg: RunConfig, params_set: str | None = None) -> Dynamics:
    """The controller's prediction model: its parameter set and, from ``[prediction]``, the motor
    and disturbance states. With ``params_set``, that vehicle's plain 13-state dynamics."""
    if params_set is not None:
        return Dynamics(load_params(params_set), cfg.params.input_model)
    pr = cfg.prediction
    return Dynamics(load_params(cfg.params.set), cfg.params.input_model, pr.motor_tau, pr.offset_free)


def build_ocp(cfg: RunConfig, dynamics: Dynamics) -> Ocp:
    """The OCP of a configuration: weights, box and soft-constraint settings.

    Raises:
        ConfigError: a path task that the OCP's box or bounds make infeasible (:func:`check_reference`).
    """
    o = cfg.ocp
    inf = math.inf
    x_min = np.r_[o.position_min, [-inf] * 4, [-o.velocity_max] * 3, [-o.rate_max] * 3]
    x_max = np.r_[o.position_max, [inf] * 4, [o.velocity_max] * 3, [o.rate_max] * 3]
    u_max = dynamics.u_max if o.u_max is None else np.full(4, o.u_max)
    Q = np.asarray(o.Q)
    extra = dynamics.nx - len(Q)  # motor / disturbance states: free, not weighted
    if extra:
        Q = np.r_[Q, np.zeros(extra)]
        x_min, x_max = np.r_[x_min, [-inf] * extra], np.r_[x_max, [inf] * extra]
    ocp = Ocp(
        dynamics=dynamics,
        Q=Q,
        R=np.asarray(o.R),
        QN=o.terminal_factor * Q,
        x_min=x_min,
        x_max=x_max,
        u_min=dynamics.u_min,
        u_max=u_max,
        soft=SoftConstraints(o.soft_l1, o.soft_l2) if o.soft else None,
        cost_scaling=o.cost_scaling,
        cost_quadrature=o.cost_quadrature,
        u_ref=None if o.u_ref is None else np.asarray(o.u_ref, dtype=float),
    )
    check_reference(cfg, ocp)
    return ocp


def check_reference(cfg: RunConfig, ocp: Ocp) -> None:
    """A path task's feasibility within ``ocp`` over the run and the horizon beyond it (the
    controller looks ``N h`` ahead); nothing for a set-point task (its box check is the config's).

    Raises:
        ConfigError: naming the path's keys and the bound it breaks.
    """
    t, tr = cfg.task, cfg.transcription
    reference = t.reference()
    if reference is None:
        return
    try:
        feasibility(reference, ocp, duration=t.max_time + tr.N * tr.h)
    except ConfigError as exc:
        keys = ", ".join(f"task.{k} = {_show(getattr(t, k))}" for k in _PATH_KEYS[t.path])
        raise ConfigError(f"task.path = {t.path.value!r} with {keys}: {exc}") from None


#: The keys that shape each path (for error messages).
_PATH_KEYS: dict[PathKind, tuple[str, ...]] = {
    PathKind.CIRCLE: ("path_center", "path_radius", "path_period"),
    PathKind.FIGURE8: ("path_center", "path_amplitudes", "path_period"),
    PathKind.HELIX: ("path_center", "path_radius", "path_period", "path_climb"),
}


def _show(value: object) -> str:
    return str([float(v) for v in value]) if isinstance(value, tuple) else f"{value:g}"


def check(cfg: RunConfig) -> RunConfig:
    """What the build step checks before anything costly is built: the OCP of ``cfg`` and its task's
    reference against it (:func:`build_ocp`). Call it before writing anything for a run; returns ``cfg``.

    Raises:
        ConfigError: as :func:`build_ocp`.
    """
    build_ocp(cfg, build_dynamics(cfg))
    return cfg


def build_transcription(cfg: RunConfig) -> Transcription:
    """The transcription of the configured method, from ``[transcription]``."""
    return cfg.transcription.for_method(cfg.method)


def prediction_options(cfg: RunConfig) -> PredictionOptions:
    """The ``[prediction]`` section: the state predictor's options."""
    return cfg.prediction


def build_controller(cfg: RunConfig, nlp: Nlp) -> NmpcController | PredictiveController:
    """The configured backend in an :class:`NmpcController`, inside a
    :class:`~crazympc.estimation.PredictiveController` when ``[prediction]`` asks for motor states,
    a disturbance estimate or delay compensation."""
    inner = _nmpc_controller(cfg, nlp)
    opts = prediction_options(cfg)
    return PredictiveController(inner, opts) if opts.active else inner


def _nmpc_controller(cfg: RunConfig, nlp: Nlp) -> NmpcController:
    s = cfg.solver
    solver = make_solver(nlp, s.backend, ipopt=s.ipopt(), fatrop=s.fatrop(), sqp=s.sqp())
    return NmpcController(nlp, solver, s.controller())


def build_plant(cfg: RunConfig) -> Plant:
    """The plant: its parameter set (default the controller's), step, integrator and realism options."""
    dyn = build_dynamics(cfg, cfg.plant.set or cfg.params.set)
    return Plant(dyn, cfg.plant.integration(), cfg.plant.realism())


def build_loop_plant(cfg: RunConfig, ocp: Ocp) -> Plant | PredictionPlant:
    """What produces the next state of the closed loop (``plant.kind``): the plant
    (:func:`build_plant`), or none: the controller's own prediction, with the configured
    transcription's discretisation of ``ocp`` after a failed solve (:mod:`crazympc.sim.prediction`)."""
    if cfg.plant.kind is PlantKind.PREDICTION:
        return PredictionPlant(build_transcription(cfg).step_map(ocp), cfg.transcription.h)
    return build_plant(cfg)


def task_states(cfg: RunConfig) -> tuple[np.ndarray, np.ndarray]:
    """Initial and reference states (13,) of the configured task.

    A set-point task starts at rest at ``task.start`` and its reference is ``task.target``; a path
    task starts at rest at the path's start point (attitude ``task.start_rpy_deg`` with the path's
    yaw added) and the reference returned is the path's state at t = 0 (the closed loop tracks
    :func:`task_reference`).
    """
    t = cfg.task
    reference = t.reference()
    roll, pitch, yaw = np.deg2rad(t.start_rpy_deg)
    if reference is None:
        x0 = hover_state(t.start)
        x0[3:7] = euler_to_quat(roll, pitch, yaw)
        return x0, hover_state(t.target)
    x_ref = reference.at(0.0)
    x0 = hover_state(x_ref[STATE.p])
    x0[STATE.q] = euler_to_quat(roll, pitch, yaw + math.radians(t.path_yaw_deg))
    return x0, x_ref


def task_reference(cfg: RunConfig) -> np.ndarray | Reference:
    """What the closed loop tracks: the target state (13,) of a set-point task, or the path."""
    reference = cfg.task.reference()
    return task_states(cfg)[1] if reference is None else reference


def loop_options(cfg: RunConfig) -> LoopOptions:
    """The closed loop's stopping rule, from ``[task]``."""
    t = cfg.task
    return LoopOptions(
        tol=t.tol,
        max_time=t.max_time,
        hold_time=t.hold_time,
        stop_at_tolerance=t.stop_at_tolerance,
        stop_rule=t.stop_rule,
        stop_count=t.stop_count,
        control_period=t.control_period,
    )


#: The tolerances of the summary's ``solves_to_<tol>m`` (m): Table II's and the authors' code's.
SOLVES_TO_TOLERANCES = (0.05, 0.01)


@dataclass
class RunResult:
    """A closed-loop run with its configuration and build time."""

    config: RunConfig
    nlp_description: str
    n_variables: int
    n_constraints: int
    build_time: float
    loop: ClosedLoopResult
    x_min: np.ndarray
    x_max: np.ndarray

    def summary(self) -> dict:
        """The headline numbers of the run (JSON-ready)."""
        lp = self.loop
        ms = lp.solve_ms()
        wall = 1e3 * np.asarray(lp.t_wall)
        ok = np.asarray(lp.success, dtype=bool)
        viol = np.asarray(lp.max_violation)[ok] if ok.any() else np.array([np.nan])
        return {
            "method": self.config.method.value,
            "preset": self.config.preset,
            "task": self.config.task_name,
            "transcription": self.nlp_description,
            "backend": self.config.solver.backend.value,
            "n_variables": self.n_variables,
            "n_constraints": self.n_constraints,
            "build_time_s": self.build_time,
            "steps": lp.steps,
            "steps_to_converge": lp.steps_to_converge,
            "time_to_converge_s": None if lp.steps_to_converge is None else lp.steps_to_converge * lp.h,
            "stopped": lp.stopped,
            "held": lp.held(),
            "final_deviation_m": lp.final_deviation,
            "max_deviation_after_reach_m": (
                None if lp.steps_to_converge is None else float(max(lp.deviation[lp.steps_to_converge :]))
            ),
            "inside_box": lp.inside_box(self.x_min, self.x_max),
            **self.tracking(),
            "failures": lp.failures,
            "solve_ms_mean": _stat(np.mean, ms),
            "solve_ms_median": _stat(np.median, ms),
            "solve_ms_p95": _stat(lambda a: np.percentile(a, 95), ms),
            "solve_ms_max": _stat(np.max, ms),
            "wall_ms_median": _stat(np.median, wall),
            "iterations_median": _stat(np.median, np.asarray(lp.iterations, dtype=float)),
            "max_violation_applied": float(np.max(viol)),
            **self.authors_metrics(),
            "config_hash": self.config.digest(),
        }

    def authors_metrics(self) -> dict:
        """The report's own measures (docs/model.md, "How the report's authors actually ran it"):
        ``solves_to_0.05m`` and ``solves_to_0.01m`` (controller steps until the position deviation
        first fell below 0.05 / 0.01 m, None if never), ``converged_in_steps`` (the step at which
        ``task.stop_rule = count`` fired, else None) and ``authors_average_ms`` (the sum of the whole
        steps' times over the number of steps plus one, ms)."""
        lp = self.loop
        return {
            **{f"solves_to_{tol:g}m": lp.solves_to(tol) for tol in SOLVES_TO_TOLERANCES},
            "converged_in_steps": lp.converged_in,
            "authors_average_ms": lp.authors_average_ms(),
        }

    def tracking(self) -> dict:
        """Tracking error of a path task over the states from ``task.settle_time`` (default one period)
        on: ``tracking_from_s``, ``tracking_rmse_m`` and ``tracking_max_error_m``, the position error
        |p - p_ref(t)| in m (all ``None`` for a set-point task, or a run that ended before the window).
        """
        start = self.config.task.tracking_from()
        if start is None:
            return {"tracking_from_s": None, "tracking_rmse_m": None, "tracking_max_error_m": None}
        lp = self.loop
        return {
            "tracking_from_s": start,
            "tracking_rmse_m": lp.tracking_rmse(start),
            "tracking_max_error_m": lp.max_tracking_error(start),
        }


def simulate(cfg: RunConfig, on_step: Callable[[ClosedLoopResult], None] | None = None) -> RunResult:
    """Build everything for ``cfg`` and run the closed loop."""
    t0 = time.perf_counter()
    dynamics = build_dynamics(cfg)
    ocp = build_ocp(cfg, dynamics)
    nlp = build_transcription(cfg).transcribe(ocp)
    controller = build_controller(cfg, nlp)
    plant = build_loop_plant(cfg, ocp)
    build_time = time.perf_counter() - t0
    loop = run_task(cfg, controller, plant, (ocp.x_min, ocp.x_max), on_step)
    return RunResult(cfg, nlp.description, nlp.w.numel(), nlp.g.numel(), build_time, loop, ocp.x_min, ocp.x_max)


def run_task(
    cfg: RunConfig,
    controller: Controller,
    plant: Plant | PredictionPlant,
    box: tuple[np.ndarray, np.ndarray],
    on_step: Callable[[ClosedLoopResult], None] | None = None,
    thrust_map: ThrustMap | None = None,
) -> ClosedLoopResult:
    """Fly the task of ``cfg`` (start, reference or path, stopping rule) with any controller on
    ``plant``, stopped once it leaves the state box ``box`` by ``task.abort_outside``; on the setpoints
    path with the ground station's ``thrust_map`` (:class:`~crazympc.sim.closed_loop.LoopOptions`)."""
    x0, _ = task_states(cfg)
    opts = loop_options(cfg)
    if thrust_map is not None:
        opts = dataclasses.replace(opts, thrust_map=thrust_map)
    return run_closed_loop(
        controller,
        plant,
        x0,
        task_reference(cfg),
        opts,
        on_step=on_step,
        abort_box=box,
        abort_margin=cfg.task.abort_outside,
    )


def _stat(fn: Callable[[np.ndarray], float], a: np.ndarray) -> float | None:
    return float(fn(a)) if len(a) else None
