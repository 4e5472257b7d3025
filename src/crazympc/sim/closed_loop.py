"""Closed-loop NMPC simulation: the seed's Algorithm 1 with a plant more accurate than the predictor.

Every control period: the controller solves for the measured state, the input it returns (a fresh
solution, or its fallback after a failed solve) is held on the plant for one period, and the
position deviation from the reference is updated. The loop stops once the deviation is within the
tolerance (after an optional hold time during which the vehicle must stay there), or after the
maximum time, or when the state becomes non-finite. With ``stop_rule = count`` (the report's
authors' loop) it stops instead once the deviation has been below the tolerance after more than
``stop_count`` steps, not necessarily consecutive. With a
:class:`~crazympc.sim.prediction.PredictionPlant` there is no plant: the next state is the step's
own prediction (and none of the realism below).

The reference is one state (13,), the set-point tasks', or a time-varying
:class:`~crazympc.references.Reference` (a path to track): at step k (time t_k = k h) a controller
with an NLP is given ``reference.horizon(t_k, N, h)``, the reference at its N+1 nodes, any other
controller ``reference.at(t_k)``, and the deviation of every logged state at time t is measured
from ``reference.at(t)``. The reference positions are recorded with the states
(``ClosedLoopResult.p_ref``) and the tracking error after a settling time is
:meth:`ClosedLoopResult.tracking_rmse` / :meth:`ClosedLoopResult.max_tracking_error`.

The plant's realism options (:class:`crazympc.sim.realism.PlantRealism`) that concern the hand-over
live here: the controller sees a state *estimate* (bias and noise, recorded in ``x_estimate``; the true
state stays in ``x``), each command joins an input queue and reaches the plant ``latency`` s after
the measurement it was computed from (until the first arrives the plant holds the controller's hover
input, or a level hover setpoint), and with ``command_path = setpoints`` the command is the
roll/pitch/yaw-rate/thrust setpoint of the plan (:mod:`crazympc.setpoint`). All randomness
of a run comes from one generator seeded by ``realism.seed``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from crazympc.controller import Controller, ControlStep, InputSource
from crazympc.dynamics import STATE, Dynamics
from crazympc.errors import ConfigError
from crazympc.estimation import PredictiveController
from crazympc.references import Reference
from crazympc.setpoint import RpytSetpoint, SetpointOptions, ThrustMap, attitude_setpoint, plan_to_setpoint
from crazympc.sim.onboard import OnboardFirmware
from crazympc.sim.plant import Plant, PlantRun
from crazympc.sim.prediction import PredictionPlant
from crazympc.sim.realism import CommandPath, estimate_state
from crazympc.sim.timing import steps_per_period


class StopRule(StrEnum):
    """When a closed loop that stops at the tolerance stops."""

    TOLERANCE = "tolerance"  # the seed's Algorithm 1: the first reach (or an unbroken hold)
    COUNT = "count"  # the report's authors' loop: below tol after more than stop_count steps in all


@dataclass(frozen=True)
class LoopOptions:
    """When the closed loop stops.

    Attributes:
        tol: Position deviation counted as reached, m.
        max_time: Longest simulated time, s (the seed's ``maxiter`` is ``max_time / h``).
        hold_time: The vehicle must stay within ``tol`` this long without a break (0: stop at the
            first reach, as the seed's Algorithm 1); a hold broken by an excursion starts again at
            the next reach, and the run stops "reached and held" only after an unbroken hold.
        stop_at_tolerance: Stop when reached (set-point tasks) or always run ``max_time`` (hover).
        stop_rule: What "reached" means: ``tolerance`` (above) or ``count``, the report's authors'
            loop: each step counts its start state when it is below ``tol`` (strictly), and the
            step on which the count first exceeds ``stop_count`` is the last (the steps need not
            be consecutive; ``hold_time`` must be 0). The step count is then
            :attr:`ClosedLoopResult.converged_in`, their "converged in N steps".
        stop_count: The count of the ``count`` rule.
        control_period: Time between two controller steps, s (``None``: the controller's own h). A
            shorter one flies as the flight loop does (50 Hz on h = 0.05 s): every period the
            controller solves again from the measured state, the plan's nodes still h apart; an
            estimator (:class:`~crazympc.estimation.PredictiveController`) is told the period.
        thrust_map: The ground station's force -> command map on the setpoints path (``None``: the
            ``fw_2025_09`` map, the emulated firmware's default); a profile's calibrated map flies as
            ``fly`` does with that profile (:func:`crazympc.crazyflie.flight.resolve_thrust_map`).
    """

    tol: float = 0.05
    max_time: float = 5.0
    hold_time: float = 0.0
    stop_at_tolerance: bool = True
    stop_rule: StopRule = StopRule.TOLERANCE
    stop_count: int = 50
    control_period: float | None = None
    thrust_map: ThrustMap | None = None

    def __post_init__(self) -> None:
        period = self.control_period
        if period is not None and not (isinstance(period, int | float) and math.isfinite(period) and period > 0):
            raise ConfigError(f"task.control_period must be a positive time in s, got {self.control_period!r}")
        for name in ("tol", "max_time"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"task.{name} must be positive, got {getattr(self, name)!r}")
        if not self.hold_time >= 0:
            raise ConfigError(f"task.hold_time must be >= 0, got {self.hold_time!r}")
        try:
            object.__setattr__(self, "stop_rule", StopRule(self.stop_rule))
        except ValueError:
            allowed = [r.value for r in StopRule]
            raise ConfigError(f"task.stop_rule must be one of {allowed}, got {self.stop_rule!r}") from None
        if isinstance(self.stop_count, bool) or not isinstance(self.stop_count, int) or self.stop_count < 0:
            raise ConfigError(f"task.stop_count must be an integer >= 0, got {self.stop_count!r}")
        if self.stop_rule is StopRule.COUNT and self.hold_time > 0:
            raise ConfigError(f"task.hold_time = {self.hold_time:g} s needs task.stop_rule = 'tolerance' (count: 0)")


@dataclass
class ClosedLoopResult:
    """Everything measured in one closed-loop run (K controller steps).

    Attributes:
        h: Controller period (the loop's control period), s.
        x_ref: Reference state (13,); with a time-varying reference, its state at t = 0.
        t: Times of the states, (K+1,) s.
        x: True plant states, (K+1, 13).
        x_estimate: The state estimate each step's controller saw, (K, 13) (the true state unless
            the plant has estimate noise or bias).
        u: Inputs the controller chose, (K, 4) (with latency they reach the plant later; with the
            setpoints path the plant is driven by ``setpoints`` instead).
        setpoints: With ``command_path = setpoints``: the setpoint sent each step, (K,); else empty.
        u_planned: First input of each step's solution, applied or not, (K, 4).
        x_plan: Each step's predicted node trajectory, (K, N+1, 13).
        source: Where each applied input came from, (K,).
        success, status, iterations, solves: Per step solver outcome.
        t_solver, t_wall: Per step solver-internal and Python wall time (latency), s.
        t_prepare: Per step preparation time for the next step (real-time iteration), s.
        max_violation: Per step largest constraint violation of the solution.
        deviation: Position deviation |p - p_ref| of every state, (K+1,) m.
        p_ref: Reference position at the time of every state, (K+1, 3) m.
        tol: Tolerance used, m.
        stopped: Why the loop ended.
        converged_in: With ``stop_rule = count``: the step at which the rule fired, else ``None``.
        reference: The time-varying reference tracked, or ``None`` for a set-point (13,) reference.
    """

    h: float
    x_ref: np.ndarray
    tol: float
    t: list[float] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    x_estimate: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    setpoints: list[RpytSetpoint] = field(default_factory=list)
    u_planned: list[np.ndarray] = field(default_factory=list)
    x_plan: list[np.ndarray] = field(default_factory=list)
    source: list[str] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    solves: list[int] = field(default_factory=list)
    t_solver: list[float] = field(default_factory=list)
    t_wall: list[float] = field(default_factory=list)
    t_prepare: list[float] = field(default_factory=list)
    max_violation: list[float] = field(default_factory=list)
    deviation: list[float] = field(default_factory=list)
    p_ref: list[np.ndarray] = field(default_factory=list)
    stopped: str = ""
    converged_in: int | None = None
    reference: Reference | None = None

    @property
    def steps(self) -> int:
        return len(self.u)

    @property
    def steps_to_converge(self) -> int | None:
        """Steps until the deviation was first within ``tol`` (None if never)."""
        for k, d in enumerate(self.deviation):
            if d <= self.tol:
                return k
        return None

    def solves_to(self, tol: float) -> int | None:
        """Controller steps (solves) until the deviation first fell below ``tol`` m (None if never)."""
        for k, d in enumerate(self.deviation):
            if d < tol:
                return k
        return None

    def authors_average_ms(self) -> float | None:
        """The report's "average solution time" as its authors computed it: the sum of the whole
        steps' times (:meth:`step_ms`) divided by the number of steps plus one, ms (None: no step)."""
        return float(np.sum(self.step_ms()) / (self.steps + 1)) if self.steps else None

    @property
    def failures(self) -> int:
        """Steps whose solve failed (their output was not applied)."""
        return int(sum(not s for s in self.success))

    @property
    def final_deviation(self) -> float:
        return float(self.deviation[-1])

    def held(self) -> bool:
        """Whether, once first within tolerance, the vehicle stayed within it to the end."""
        k = self.steps_to_converge
        return k is not None and max(self.deviation[k:]) <= self.tol

    def bound_excursion(self, x_min: np.ndarray, x_max: np.ndarray) -> float:
        """How far any plant state went outside [x_min, x_max] (0 inside; model-only states aside)."""
        x = np.asarray(self.x)
        lo, hi = np.asarray(x_min)[: STATE.size], np.asarray(x_max)[: STATE.size]
        return float(max(0.0, np.max(lo - x), np.max(x - hi)))

    def inside_box(self, x_min: np.ndarray, x_max: np.ndarray, margin: float = 1e-6) -> bool:
        """Whether every plant state stayed inside [x_min - margin, x_max + margin]."""
        return self.bound_excursion(x_min, x_max) <= margin

    def step_ms(self) -> np.ndarray:
        """Computation per step, ms: the latency until the input was known plus the preparation for
        the next step (real-time iteration), (K,)."""
        return 1e3 * (np.asarray(self.t_wall, dtype=float) + np.asarray(self.t_prepare, dtype=float))

    def solve_ms(self) -> np.ndarray:
        return 1e3 * np.asarray(self.t_solver)

    def tracking_errors(self, settle_time: float = 0.0) -> np.ndarray:
        """Position deviations (m) of the states at t >= ``settle_time`` s (the tracking window)."""
        t = np.asarray(self.t)
        return np.asarray(self.deviation)[t >= settle_time - 1e-9 * max(1.0, self.h)]

    def tracking_rmse(self, settle_time: float = 0.0) -> float | None:
        """Root-mean-square position deviation over the states at t >= ``settle_time``, m (None if
        no state is in the window)."""
        e = self.tracking_errors(settle_time)
        return float(np.sqrt(np.mean(e**2))) if len(e) else None

    def max_tracking_error(self, settle_time: float = 0.0) -> float | None:
        """Largest position deviation over the states at t >= ``settle_time``, m (None if none)."""
        e = self.tracking_errors(settle_time)
        return float(e.max()) if len(e) else None


def run_closed_loop(
    controller: Controller,
    plant: Plant | PredictionPlant,
    x0: np.ndarray,
    x_ref: np.ndarray | Reference,
    options: LoopOptions | None = None,
    on_step: Callable[[ClosedLoopResult], None] | None = None,
    abort_box: tuple[np.ndarray, np.ndarray] | None = None,
    abort_margin: float = 0.5,
) -> ClosedLoopResult:
    """Run Algorithm 1.

    Args:
        controller: The NMPC controller or a baseline; its ``h`` (or, without one, its NLP's ``h``)
            is the control period.
        plant: The simulated vehicle with its realism options (h must be an integer multiple of its
            dt), or a :class:`~crazympc.sim.prediction.PredictionPlant` (no plant).
        x0: Initial state (13,).
        x_ref: Reference state (13,), or a time-varying :class:`~crazympc.references.Reference`.
        options: Stopping rule.
        on_step: Called after every step with the result so far (progress bars, streaming writers).
        abort_box: State bounds (x_min, x_max); the run stops once the position leaves them by more
            than ``abort_margin`` m (a geofence: what a flight supervisor would do).

    Raises:
        ConfigError: h not a multiple of the plant step, or a non-finite initial state/reference.
    """
    opts = options or LoopOptions()
    h_plan = control_period(controller)
    h = h_plan if opts.control_period is None else float(opts.control_period)
    x = np.asarray(x0, dtype=float)
    if x.shape != (STATE.size,) or not np.isfinite(x).all():
        raise ConfigError(f"initial state must be 13 finite numbers, got {x.tolist()}")
    reference = x_ref if isinstance(x_ref, Reference) else None
    x_ref = np.asarray(x_ref if reference is None else reference.at(0.0), dtype=float)
    reference_at, command_reference = _reference_functions(x_ref, reference, controller, h, h_plan)
    if x_ref.shape != (STATE.size,) or not np.isfinite(x_ref).all():
        raise ConfigError(f"reference state must be 13 finite numbers, got {x_ref.tolist()}")
    if isinstance(plant, PredictionPlant):
        drive: _Prediction | _Drive = _Prediction(plant, x)
    else:
        drive = _Drive(plant, controller, h, h_plan, x, opts.thrust_map)
    told = {"dt": h} if h != h_plan and isinstance(controller, PredictiveController) else {}
    res = ClosedLoopResult(h=h, x_ref=x_ref, tol=opts.tol, reference=reference)
    _record_state(res, 0.0, x, x_ref)
    stop = _Stop(opts, h, res.deviation[0])
    for k in range(math.ceil(opts.max_time / h - 1e-9)):
        res.stopped = stop.before(k, res.deviation[-1])
        if res.stopped:
            break
        x_est = drive.measure(x)
        step = controller.step(x_est, command_reference(k), **told)
        x, setpoint = drive.advance(k, x_est, step)
        _record_step(res, step, x_est, setpoint)
        _record_state(res, (k + 1) * h, x, reference_at((k + 1) * h))
        if on_step is not None:
            on_step(res)
        res.stopped = _abort_reason(x, abort_box, abort_margin)
        if res.stopped:
            break
        stop.after(k + 1, res.deviation[-1])
    if not res.stopped:
        res.stopped = stop.final(res.steps)
    res.converged_in = stop.fired_at if stop.count_rule and res.stopped == stop.reason() else None
    return res


class _Stop:
    """The stopping rule's state over one run (:class:`LoopOptions`)."""

    def __init__(self, opts: LoopOptions, h: float, deviation0: float):
        self.opts = opts
        self.count_rule = opts.stop_rule is StopRule.COUNT
        self.hold_steps = 0 if self.count_rule else math.ceil(opts.hold_time / h - 1e-9)
        self.reached_at: int | None = 0 if deviation0 <= opts.tol and not self.count_rule else None
        self.below = 0  # count rule: steps whose start state was below tol
        self.fired_at: int | None = None

    def reason(self) -> str:
        if self.count_rule:
            return f"below tol after more than {self.opts.stop_count} steps"
        return "reached" if self.hold_steps == 0 else "reached and held"

    def before(self, k: int, deviation: float) -> str:
        """Why to stop before step k, whose start state is ``deviation`` m from the reference ("" to go on)."""
        if not self.opts.stop_at_tolerance:
            return ""
        if self.count_rule:
            if self.fired_at is not None:
                return self.reason()
            self.below += deviation < self.opts.tol
            if self.below > self.opts.stop_count:
                self.fired_at = k + 1  # this step is the last: the authors' loop solves, then stops
            return ""
        if self.reached_at is not None and k - self.reached_at >= self.hold_steps:
            return self.reason()
        return ""

    def after(self, steps: int, deviation: float) -> None:
        """Account the state after ``steps`` steps, at ``deviation`` m from the reference (tolerance rule)."""
        if self.count_rule:
            return
        tol = self.opts.tol
        if deviation > tol and self.hold_steps > 0:
            self.reached_at = None  # a hold must be unbroken: it starts again when next within tolerance
        if self.reached_at is None and deviation <= tol:
            self.reached_at = steps

    def final(self, steps: int) -> str:
        """Why the run ended after its last step, when nothing stopped it earlier."""
        if self.count_rule:
            return self.reason() if self.fired_at is not None else "max time"
        reached = self.reached_at is not None and self.opts.stop_at_tolerance
        return self.reason() if reached and steps - self.reached_at >= self.hold_steps else "max time"


class _Drive:
    """The plant side of a run on a :class:`Plant`: state estimate, command path, latency queue."""

    def __init__(
        self,
        plant: Plant,
        controller: Controller,
        h: float,
        h_plan: float,
        x0: np.ndarray,
        thrust_map: ThrustMap | None = None,
    ):
        self.plant, self.n = plant, steps_per_period(h, plant.config.dt)
        self.rng = np.random.default_rng(plant.realism.seed)
        model = controller_dynamics(controller)
        self.commands, self.run = _start_plant(plant, model, h, h_plan, x0, self.rng, thrust_map)
        self.queue: deque[tuple[int, Any]] = deque()  # (plant step at which it arrives, command)

    def measure(self, x: np.ndarray) -> np.ndarray:
        realism = self.plant.realism
        return estimate_state(x, realism, self.rng) if realism.has_estimate_error else x

    def advance(self, k: int, x_est: np.ndarray, step: ControlStep) -> tuple[np.ndarray, RpytSetpoint | None]:
        """Queue step k's command and run the plant one period: (true state, setpoint sent or None)."""
        n, commands = self.n, self.commands
        command: Any = step.u if commands is None else commands.setpoint(step)
        self.queue.append((k * n + self.plant.latency_steps, command))
        x = self.run.advance(n, _arrivals(self.queue, k * n, (k + 1) * n))
        return x, None if commands is None else command


class _Prediction:
    """The "plant" side of a run without a plant: the step's own prediction (:mod:`crazympc.sim.prediction`)."""

    def __init__(self, plant: PredictionPlant, x0: np.ndarray):
        self.plant = plant

    def measure(self, x: np.ndarray) -> np.ndarray:
        return x

    def advance(self, k: int, x_est: np.ndarray, step: ControlStep) -> tuple[np.ndarray, None]:
        return self.plant.next_state(x_est, step), None


def _start_plant(
    plant: Plant,
    model: Dynamics,
    h: float,
    h_plan: float,
    x: np.ndarray,
    rng: np.random.Generator,
    thrust_map: ThrustMap | None = None,
) -> tuple[PlanSetpoints | None, PlantRun]:
    """The ground station's setpoint conversion (None on the motors path) and the started plant run.

    On the setpoints path the plant gets the emulated firmware as its onboard controller, and
    holds a level hover setpoint until the first command; on the motors path the model's hover input.
    """
    if plant.realism.command_path is not CommandPath.SETPOINTS:
        return None, plant.start(x, rng, model.hover_input())
    commands = PlanSetpoints(model, h_plan, period=h, thrust_map=thrust_map)
    onboard = OnboardFirmware(plant.nominal_dynamics, plant.config.dt)
    return commands, plant.start(x, rng, commands.hover(), onboard)


def _arrivals(queue: deque[tuple[int, Any]], start: int, end: int) -> list[tuple[int, Any]]:
    """The queued commands that arrive in plant steps [start, end), as offsets from ``start``."""
    events = []
    while queue and queue[0][0] < end:
        arrival, cmd = queue.popleft()
        events.append((arrival - start, cmd))
    return events


def _record_step(res: ClosedLoopResult, step: ControlStep, x_est: np.ndarray, setpoint: RpytSetpoint | None) -> None:
    """Append one controller step's outcome (all but the state it led to)."""
    sol = step.solution
    res.x_estimate.append(x_est.copy())
    if setpoint is not None:
        res.setpoints.append(setpoint)
    res.u.append(step.u)
    res.u_planned.append(sol.u[0] if np.isfinite(sol.u[0]).all() else np.full(4, np.nan))
    res.x_plan.append(sol.x)
    res.source.append(step.source.value)
    res.success.append(step.source is InputSource.SOLUTION)
    res.status.append(sol.status)
    res.iterations.append(sol.iterations)
    res.solves.append(step.solves)
    res.t_solver.append(step.t_solver)
    res.t_wall.append(step.t_wall)
    res.t_prepare.append(step.t_prepare)
    res.max_violation.append(sol.max_violation)


def _record_state(res: ClosedLoopResult, t: float, x: np.ndarray, ref: np.ndarray) -> None:
    """Append a state at time ``t`` with its reference position and deviation."""
    res.t.append(t)
    res.x.append(x.copy())
    res.deviation.append(_deviation(x, ref))
    res.p_ref.append(np.array(ref[STATE.p]))


def _abort_reason(x: np.ndarray, abort_box: tuple[np.ndarray, np.ndarray] | None, margin: float) -> str:
    """Why the run must stop at state ``x`` ("" to go on): a non-finite state, or outside the box."""
    if not np.isfinite(x).all():
        return "non-finite state"
    if abort_box is not None and _outside(x, abort_box, margin):
        return f"left the box by more than {margin:g} m"
    return ""


def control_period(controller: Controller) -> float:
    """A controller's period h, s: its ``h``, or for older duck-typed controllers ``nlp.h``."""
    h = getattr(controller, "h", None)
    return float(controller.nlp.h if h is None else h)  # type: ignore[attr-defined]


def controller_dynamics(controller: Controller) -> Dynamics:
    """The controller's model: its ``dynamics``, or its NLP's."""
    dyn = getattr(controller, "dynamics", None)
    return dyn if dyn is not None else controller.nlp.ocp.dynamics  # type: ignore[attr-defined]


def reference_nodes(controller: Controller) -> int | None:
    """N of a controller that takes its reference node by node ((N+1, 13), an NLP's), or None for
    one that takes a single state (13,): one without an NLP, or one that says so with
    ``takes_reference_horizon = False``."""
    nlp = getattr(controller, "nlp", None)
    if nlp is None or not getattr(controller, "takes_reference_horizon", True):
        return None
    return int(nlp.N)


def _reference_functions(
    x_ref: np.ndarray, reference: Reference | None, controller: Controller, h: float, h_plan: float
) -> tuple[Callable[[float], np.ndarray], Callable[[int], np.ndarray]]:
    """(time t -> the reference state (13,) at t, step k -> what the controller is given at t_k = k h;
    h the control period, the horizon's nodes h_plan apart).

    A set-point (``reference is None``): ``x_ref`` at every time and step. A time-varying reference:
    ``reference.at(t)``, and per step its horizon (for a controller with an NLP) or ``at(t_k)``.
    """
    if reference is None:
        return (lambda t: x_ref), (lambda k: x_ref)
    N = reference_nodes(controller)
    if N is None:
        return reference.at, (lambda k: reference.at(k * h))
    return reference.at, (lambda k: reference.horizon(k * h, N, h_plan))


def _deviation(x: np.ndarray, x_ref: np.ndarray) -> float:
    return float(np.linalg.norm(x[STATE.p] - x_ref[STATE.p]))


def _outside(x: np.ndarray, box: tuple[np.ndarray, np.ndarray], margin: float) -> bool:
    p, lo, hi = x[STATE.p], box[0][STATE.p], box[1][STATE.p]
    return bool(np.any(p < lo - margin) or np.any(p > hi + margin))


class PlanSetpoints:
    """The ground station's side of the setpoints path: a controller step -> an rpyt setpoint (also
    what :mod:`crazympc.experiments.study` records as the setpoints that would be sent).

    As the flight loop does (:mod:`crazympc.crazyflie.flight`): a fresh plan is converted at t = 0;
    after a failed solve the last successful plan is sampled as far along as it has aged; once the
    controller falls back to hover, a level setpoint with the model's weight. Default setpoint
    options and, unless another is given, the ``fw_2025_09`` thrust map (the emulated firmware's default).
    """

    def __init__(self, dynamics: Dynamics, h: float, period: float | None = None, thrust_map: ThrustMap | None = None):
        self.dynamics, self.h = dynamics, h
        self.period = h if period is None else period  # time between two setpoints, s
        self.thrust_map = ThrustMap() if thrust_map is None else thrust_map
        self.options = SetpointOptions()
        self._plan: tuple[np.ndarray, np.ndarray] | None = None
        self._age = 0

    def hover(self) -> RpytSetpoint:
        """Level, no yaw rate, the thrust that holds the controller's model."""
        weight = self.dynamics.params.mass * self.dynamics.params.gravity
        return attitude_setpoint(0.0, 0.0, 0.0, weight, self.thrust_map, self.options)

    def setpoint(self, step: ControlStep) -> RpytSetpoint:
        if step.source is InputSource.SOLUTION:
            self._plan, self._age = (step.solution.x, step.solution.u), 0
        else:
            self._age += 1
        if step.source is InputSource.HOVER or self._plan is None:
            return self.hover()
        x_plan, u_plan = self._plan
        t = self._age * self.period
        return plan_to_setpoint(x_plan, u_plan, self.h, self.dynamics, self.thrust_map, self.options, t=t).setpoint
