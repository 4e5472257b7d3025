"""From a :class:`~crazympc.config.RunConfig` to a finished closed-loop run.

parameters -> dynamics -> Ocp -> transcription -> Nlp -> solver -> controller -> plant -> loop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crazympc.config import Method, RunConfig
from crazympc.controller import Controller, ControllerOptions, NmpcController
from crazympc.dynamics import STATE, Dynamics, euler_to_quat, hover_state
from crazympc.estimation import PredictionOptions, PredictiveController
from crazympc.ocp import Ocp, SoftConstraints
from crazympc.params import load_params
from crazympc.references import Reference
from crazympc.sim.closed_loop import ClosedLoopResult, LoopOptions, run_closed_loop
from crazympc.sim.plant import Plant, PlantConfig
from crazympc.solvers import FatropOptions, IpoptOptions, SqpOptions, make_solver
from crazympc.solvers.codegen import CompileOptions
from crazympc.transcription import DirectCollocation, MultipleShooting, Nlp, Transcription


def build_dynamics(cfg: RunConfig, params_set: str | None = None) -> Dynamics:
    """The controller's prediction model: its parameter set and, from ``[prediction]``, the motor
    and disturbance states. With ``params_set``, that vehicle's plain 13-state dynamics."""
    if params_set is not None:
        return Dynamics(load_params(params_set), cfg.params.input_model)
    pr = cfg.prediction
    return Dynamics(load_params(cfg.params.set), cfg.params.input_model, pr.motor_tau, pr.offset_free)


def build_ocp(cfg: RunConfig, dynamics: Dynamics) -> Ocp:
    """The OCP of a configuration: weights, box and soft-constraint settings."""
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
    return Ocp(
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
    )


def build_transcription(cfg: RunConfig) -> Transcription:
    t = cfg.transcription
    if cfg.method is Method.DMS:
        return MultipleShooting(N=t.N, h=t.h, substeps=t.substeps)
    return DirectCollocation(N=t.N, h=t.h, degree=t.degree, scheme=t.scheme, condensed=t.condensed)


def prediction_options(cfg: RunConfig) -> PredictionOptions:
    p = cfg.prediction
    return PredictionOptions(
        motor_tau=p.motor_tau, offset_free=p.offset_free, observer_gain=p.observer_gain, delay=p.delay
    )


def build_controller(cfg: RunConfig, nlp: Nlp) -> NmpcController | PredictiveController:
    """The configured backend in an :class:`NmpcController`, inside a
    :class:`~crazympc.estimation.PredictiveController` when ``[prediction]`` asks for motor states,
    a disturbance estimate or delay compensation."""
    inner = _nmpc_controller(cfg, nlp)
    opts = prediction_options(cfg)
    return PredictiveController(inner, opts) if opts.active else inner


def _nmpc_controller(cfg: RunConfig, nlp: Nlp) -> NmpcController:
    s = cfg.solver
    ipopt = IpoptOptions(
        tol=s.tol,
        max_iter=s.max_iter,
        acceptable=s.acceptable,
        mu_init_warm=s.mu_init_warm,
        warm_bound_push=s.warm_bound_push,
    )
    sqp = SqpOptions(
        max_iter=s.sqp_max_iter,
        tol=s.sqp_tol,
        qp_tol=s.qp_tol,
        qp_mode=s.qp_mode,
        hpipm=s.hpipm,
        hessian=s.hessian,
        rti_correction=s.rti_correction,
        prepare_threads=s.prepare_threads,
        compile=CompileOptions(
            enabled=s.compile,
            compiler=s.compiler,
            flags=tuple(s.compile_flags.split()),
            cache_dir=None if s.cache_dir is None else Path(s.cache_dir),
        ),
    )
    fatrop = FatropOptions(tol=s.fatrop_tol, max_iter=s.max_iter)
    solver = make_solver(nlp, s.backend, ipopt=ipopt, fatrop=fatrop, sqp=sqp)
    return NmpcController(nlp, solver, ControllerOptions(warm_start=s.warm_start, retry_cold=s.retry_cold))


def build_plant(cfg: RunConfig) -> Plant:
    """The plant: its parameter set (default the controller's), step, integrator and realism options."""
    dyn = build_dynamics(cfg, cfg.plant.set or cfg.params.set)
    return Plant(dyn, PlantConfig(dt=cfg.plant.dt, integrator=cfg.plant.integrator), cfg.plant.realism())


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
    t = cfg.task
    return LoopOptions(tol=t.tol, max_time=t.max_time, hold_time=t.hold_time, stop_at_tolerance=t.stop_at_tolerance)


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
            "config_hash": self.config.digest(),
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
    plant = build_plant(cfg)
    build_time = time.perf_counter() - t0
    loop = run_task(cfg, controller, plant, (ocp.x_min, ocp.x_max), on_step)
    return RunResult(cfg, nlp.description, nlp.w.numel(), nlp.g.numel(), build_time, loop, ocp.x_min, ocp.x_max)


def run_task(
    cfg: RunConfig,
    controller: Controller,
    plant: Plant,
    box: tuple[np.ndarray, np.ndarray],
    on_step: Callable[[ClosedLoopResult], None] | None = None,
) -> ClosedLoopResult:
    """Fly the task of ``cfg`` (start, reference or path, stopping rule) with any controller on
    ``plant``, stopped once it leaves the state box ``box`` by ``task.abort_outside``."""
    x0, _ = task_states(cfg)
    return run_closed_loop(
        controller,
        plant,
        x0,
        task_reference(cfg),
        loop_options(cfg),
        on_step=on_step,
        abort_box=box,
        abort_margin=cfg.task.abort_outside,
    )


def _stat(fn: Callable[[np.ndarray], float], a: np.ndarray) -> float | None:
    return float(fn(a)) if len(a) else None
