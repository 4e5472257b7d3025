"""The solve worker: controller steps one at a time in a worker thread, collected by a deadline.

With a synchronous clock (simulated time, :class:`crazympc.crazyflie.simlink.SimClock`) a step runs
inline and its result exists once the step's simulated cost has elapsed.
"""

from __future__ import annotations

import concurrent.futures
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from crazympc.controller import Controller, ControlStep
from crazympc.crazyflie.link import Clock


@dataclass
class SolveOutcome:
    """What a period's solve produced.

    Attributes:
        fresh: A successful solution arrived within the period.
        reason: Why not (for the log and the supervisor's events).
        step: The controller step collected in the period (``None``: none).
        x_pred: The (predicted) state it was solved from.
        horizon: Its prediction horizon (state age plus latency), s.
        solve_s: Its wall time, s.
        late: It missed its period's deadline.
    """

    fresh: bool
    reason: str
    step: ControlStep | None = None
    x_pred: np.ndarray | None = None
    horizon: float | None = None
    solve_s: float | None = None
    late: bool = False

    def log_fields(self) -> dict[str, Any]:
        """The flight log's fields of this solve."""
        step = self.step
        sol = getattr(step, "solution", None) if step is not None else None
        return {
            "x_pred": self.x_pred,
            "pred_horizon": self.horizon,
            "solve_s": self.solve_s,
            "late": self.late,
            "solve_note": self.reason,
            "solver_success": None if sol is None else bool(getattr(sol, "success", False)),
            "solver_status": None if sol is None else str(getattr(sol, "status", "")),
            "solver_iterations": None if sol is None else getattr(sol, "iterations", None),
            "solver_time_s": None if step is None else getattr(step, "t_solver", None),
            "solver_calls": None if step is None else getattr(step, "solves", None),
            "plan_u0": None if sol is None else np.asarray(sol.u)[0],
            "plan_x1": None if sol is None else np.asarray(sol.x)[1],
        }


@dataclass
class Job:
    """One controller step: launched at ``t_launch`` for a plan starting at ``t0`` (loop clock, s)."""

    t_launch: float
    t0: float
    x_pred: np.ndarray
    horizon: float
    future: concurrent.futures.Future | None = None
    step: ControlStep | None = None
    t_done: float | None = None
    wall: float | None = None
    options: dict[str, Any] | None = None  # extra keyword arguments of the step (the estimator's dt)


class SolveRunner:
    """Runs controller steps one at a time in a worker thread (inline for a synchronous clock)."""

    def __init__(self, controller: Controller, clock: Clock):
        self.controller = controller
        self.clock = clock
        self.synchronous = bool(getattr(clock, "synchronous", False))
        self._pool = (
            None
            if self.synchronous
            else concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="crazympc-solve")
        )
        self.job: Job | None = None

    @property
    def busy(self) -> bool:
        return self.job is not None

    def launch(
        self, x_pred: np.ndarray, x_ref: np.ndarray, t0: float, horizon: float, options: dict[str, Any] | None = None
    ) -> None:
        """Start ``controller.step(x_pred, x_ref, **options)`` for a plan that takes effect at ``t0``."""
        job = Job(self.clock.now(), t0, x_pred, horizon, options=options)
        self.job = job
        if self.synchronous:
            self._run(job, x_ref)
        else:
            assert self._pool is not None
            job.future = self._pool.submit(self._run, job, x_ref)

    def _run(self, job: Job, x_ref: np.ndarray) -> None:
        w0 = time.perf_counter()
        step = (
            self.controller.step(job.x_pred, x_ref, **job.options)
            if job.options
            else self.controller.step(job.x_pred, x_ref)
        )
        job.wall = time.perf_counter() - w0
        job.step = step
        if self.synchronous:
            # simulated time: the result exists once the solve's simulated cost has elapsed
            cost_fn = getattr(self.clock, "solve_cost", None)
            cost = float(cost_fn(step, job.wall)) if cost_fn is not None else 0.0
            job.t_done = job.t_launch + max(cost, 0.0)
        else:
            job.t_done = self.clock.now()

    def collect(self, deadline: float) -> Job | None:
        """The running job once finished (waiting at most until ``deadline``), else ``None``."""
        job = self.job
        if job is None:
            return None
        if self.synchronous:
            assert job.t_done is not None
            if job.t_done > deadline + 1e-12:
                self.clock.sleep_until(deadline)
                return None
            if job.t_done > self.clock.now():
                self.clock.sleep_until(job.t_done)
        elif job.future is not None:
            try:
                job.future.result(timeout=max(deadline - self.clock.now(), 0.0))
            except concurrent.futures.TimeoutError:
                return None
        self.job = None
        return job

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


def status(step: Any) -> str:
    """The solver status of a step (``unknown`` without one)."""
    return str(getattr(getattr(step, "solution", None), "status", "unknown"))


def succeeded(step: Any) -> bool:
    """The step's input came from a successful solution."""
    if step is None:
        return False
    source = getattr(step, "source", None)
    sol = getattr(step, "solution", None)
    return str(source) == "solution" and sol is not None and bool(getattr(sol, "success", False))
