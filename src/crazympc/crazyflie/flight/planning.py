"""The plan being flown: each period the measured state is predicted to when a new plan takes effect,
projected into the OCP's box, solved in the worker by the period's deadline, and a successful plan
replaces the old one; the loop latency is measured from the solves."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from crazympc.controller import Controller
from crazympc.crazyflie.flight.prediction import DelayPredictor, Plan, on_the_ground
from crazympc.crazyflie.flight.result import FlightStats
from crazympc.crazyflie.flight.worker import Job, SolveOutcome, SolveRunner, status, succeeded
from crazympc.crazyflie.link import Link
from crazympc.crazyflie.supervisor import Phase
from crazympc.dynamics import STATE, Dynamics
from crazympc.flight_options import FlightOptions


class Planner:
    """Solves for the plan to fly and keeps the last good one.

    Args:
        controller: What is solved (its period ``h``, s).
        link: The vehicle (its clock; the latest state for a solve after a late one).
        dynamics: The controller's model (the delay compensation).
        opts: The flight's options (delay compensation, projection, deadline margin, rate).
        bounds: The OCP's state bounds (13,) each: the velocity and rate part is the projection box.
        h: The controller's interval length, s.
        stats: The flight's counters (solve times, failures, overruns).

    Attributes:
        plan: The last good plan (``None`` before the first).
        latency: Expected solve duration, s (80th percentile of the last ten once measured).
    """

    def __init__(
        self,
        controller: Controller,
        link: Link,
        dynamics: Dynamics,
        opts: FlightOptions,
        bounds: tuple[np.ndarray, np.ndarray],
        h: float,
        stats: FlightStats,
    ):
        self.link, self.clock, self.opts, self.h, self.stats = link, link.clock, opts, h, stats
        self.period = opts.period
        x_min, x_max = (np.asarray(b, float) for b in bounds)
        # the projection box: a fraction of the velocity and rate bounds, nothing else
        self.x_lo, self.x_hi = np.full(STATE.size, -np.inf), np.full(STATE.size, np.inf)
        for sl in (STATE.v, STATE.w):
            frac = 1.0 if opts.box_projection is None else opts.box_projection
            self.x_lo[sl], self.x_hi[sl] = frac * x_min[sl], frac * x_max[sl]
        self.predictor = DelayPredictor(dynamics, opts.motor_time_constant, opts.setpoint)
        self.runner = SolveRunner(controller, self.clock)
        self.plan: Plan | None = None
        self.latency = 0.5 * self.period
        self.durations: deque[float] = deque(maxlen=10)

    def _launch(self, sample: Any, x_ref: np.ndarray, phase: Phase) -> None:
        """Predict the state to when the new plan will take effect and start solving from it."""
        opts = self.opts
        t0 = self.clock.now() + self.latency
        t_state = sample.t - opts.link_latency
        x_meas = sample.x
        on_ground = x_meas[2] < opts.supervisor.land_cut_height and phase is Phase.TAKEOFF
        if opts.delay_compensation and not on_ground:
            x_pred = self.predictor.predict(x_meas, t_state, t0, self.plan)
        else:
            x_pred = x_meas.copy()
        x_pred = on_the_ground(x_pred)
        if opts.box_projection is not None:
            x_pred = np.clip(x_pred, self.x_lo, self.x_hi)
        self.runner.launch(x_pred, x_ref, t0, t0 - t_state)

    def solve(self, t: float, sample: Any, x_ref: np.ndarray, phase: Phase) -> SolveOutcome:
        """This period's solve (the period started at ``t``), with a deadline at its end.

        A solve still running from an earlier period is waited for first (its plan, if it succeeded,
        becomes the fallback); then a new solve starts from the latest state. A solve that misses the
        deadline keeps running and is collected in a later period.
        """
        runner = self.runner
        deadline = t + self.period - self.opts.deadline_margin
        late: Job | None = None
        if runner.busy:
            late = runner.collect(deadline)
            if late is None:
                return SolveOutcome(False, "the previous solve is still running")
            self._finish_job(late)
            latest = self.link.latest_state()
            if latest is not None and np.isfinite(latest.x).all():
                sample = latest
        self._launch(sample, x_ref, phase)
        job = runner.collect(deadline)
        if job is None:
            self.stats.overruns += 1
            if late is not None:
                reason = (
                    "late solution (missed its deadline): its plan is the fallback"
                    if succeeded(late.step)
                    else f"late solve failed: {status(late.step)}"
                )
                return SolveOutcome(False, reason, late.step, late.x_pred, late.horizon, late.wall, late=True)
            return SolveOutcome(False, f"solve missed its deadline ({1e3 * self.period:.0f} ms period)", late=True)
        ok = self._finish_job(job)
        out = SolveOutcome(ok, "", job.step, job.x_pred, job.horizon, job.wall)
        if not ok:
            out.reason = f"solver failure: {status(job.step)}"
        return out

    def _finish_job(self, job: Job) -> bool:
        """Account for a finished job; keep its plan if it succeeded."""
        duration = (job.t_done if job.t_done is not None else self.clock.now()) - job.t_launch
        # the 80th percentile of the last ten: a solver that slows down is not underestimated for long
        self.durations.append(min(duration, 5.0 * self.period))
        self.latency = float(np.percentile(self.durations, 80))
        self.stats.solve_times.append(job.wall if job.wall is not None else duration)
        if self.accept(job.step, job.t0):
            return True
        self.stats.failures += 1
        return False

    def accept(self, step: Any, t0: float) -> bool:
        """Keep the plan of ``step`` anchored at ``t0`` if it succeeded and is finite."""
        if not succeeded(step):
            return False
        sol = step.solution
        x, u = np.asarray(sol.x, dtype=float), np.asarray(sol.u, dtype=float)
        if not (np.isfinite(x).all() and np.isfinite(u).all()):
            return False
        self.plan = Plan(t0, x, u, self.h)
        return True

    def close(self) -> None:
        self.runner.close()
