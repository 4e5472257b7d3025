"""The flight loop: NMPC on a (real or virtual) Crazyflie through cflib, under the supervisor.

One period of :func:`fly` (rate ``FlightOptions.rate_hz``, independent of the controller's h):

1. read the latest logged state and battery; the supervisor applies its safety rules and advances
   the phase (:mod:`crazympc.crazyflie.supervisor`);
2. **delay compensation**: the measured state is predicted forward, with the project's dynamics and
   the inputs already sent and those of the plan being flown (through the motor lag), over its age
   plus the measured loop latency (80th percentile of the last ten solve durations, plus
   ``link_latency``), to the time the new plan takes effect; its velocity and rates are then clipped
   into 80 % of the OCP's bounds (``box_projection``);
3. the NMPC is solved from that state for the phase's reference (take-off point; the task target,
   approached along a straight-line ramp at ``reference_speed``; a descending landing ramp), with the
   OCP's motor-speed bound lowered to what the thrust map can deliver, in a worker thread with a
   deadline of one period: a late solve is not applied in its period; once it has finished its plan
   becomes the fallback plan and the next solve starts at once (a solver slower than the period flies
   on its late plans, sampled at the current time);
4. the input source (fresh solution, previous plan sampled at the current time, hover controller,
   safe landing) is chosen by the supervisor, turned into a ``send_setpoint`` setpoint
   (:mod:`crazympc.setpoint`) with the online thrust correction
   (:mod:`crazympc.crazyflie.adaptation`) applied, and sent;
5. one JSON line goes to the flight log (:mod:`crazympc.crazyflie.flightlog`).

The sequence: connect (with a timeout), wait for the first state, warm the solver up on it, unlock the
thrust with one zero setpoint, TAKEOFF to ``takeoff_height`` above the start, TRACK the configured
task's target, HOLD it for ``hold_time``, LAND, motors off, zero setpoints for ``final_zero_time`` (so
that the firmware does not lock), close the link. Ctrl-C is counted by a signal handler while flying
(first: land in place; second: motors off). The controller is duck-typed: anything with ``nlp.h``
and ``step(x, x_ref) -> ControlStep`` (``u``, ``source``, ``solution.x/u/success/status``,
``t_wall``) flies, whatever its backend.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import casadi as ca
import numpy as np

from crazympc.config import RunConfig
from crazympc.crazyflie.adaptation import AdaptationOptions, ThrustAdaptation
from crazympc.crazyflie.calibration import VehicleProfile
from crazympc.crazyflie.flightlog import FlightLogWriter
from crazympc.crazyflie.hover import HoverController, HoverGains
from crazympc.crazyflie.link import (
    CflibLink,
    Clock,
    Link,
    StateSample,
    install_sigint_counter,
    restore_sigint,
    rotation,
    send_zero_setpoints,
)
from crazympc.crazyflie.supervisor import (
    InputMode,
    LandMode,
    Observation,
    Phase,
    Supervisor,
    SupervisorConfig,
    Transition,
)
from crazympc.dynamics import STATE, Dynamics, hover_state
from crazympc.errors import ConfigError, CrazyMpcError, LinkError
from crazympc.integrators import rk4
from crazympc.records import provenance
from crazympc.setpoint import (
    Setpoint,
    SetpointOptions,
    ThrustMap,
    ThrustMapPreset,
    attitude_setpoint,
    inputs_for_thrust,
    mean_thrust,
    plan_to_setpoint,
    sample_inputs,
    total_thrust,
)

logger = logging.getLogger(__name__)


class Controller(Protocol):
    """What the flight loop needs of a controller (:class:`crazympc.controller.NmpcController` fits)."""

    nlp: Any

    def step(self, x: np.ndarray, x_ref: np.ndarray) -> Any: ...


@dataclass(frozen=True)
class FlightOptions:
    """How a flight is flown (SI units).

    Attributes:
        rate_hz: Control rate: one solve and one setpoint per period. With IPOPT at N = 20, h = 0.05 s
            (5 ms per iteration here) dms keeps 20 Hz and dc 10 Hz; the real-time backends are meant
            for 50-100 Hz.
        takeoff_height: Height of the take-off point above the start, m (``None``: the task's start
            height if at least 0.1 m, else 0.3 m).
        hold_time: Time to stay within the task tolerance before landing, s.
        takeoff_tol: Deviation that ends the take-off, m.
        takeoff_timeout, task_timeout, land_timeout: Phase time limits, s.
        land_speed: Descent speed of the landing reference, m/s.
        land_cut_height: Below this height the motors are cut, m.
        geofence_margin: The geofence is the OCP's position box enlarged by this, m.
        stale_after: A state older than this is stale (LAND blind), s.
        battery_min: LAND below this battery voltage, V.
        max_plan_age: Longest use of a previous plan after a failed or late solve, s.
        max_hover_time: Then the hover controller for at most this long, s; then LAND.
        blind_land_time: Open-loop descent time without a usable state, s.
        delay_compensation: Predict the measured state forward by the measured latency.
        link_latency: Assumed one-way transport delay of log data, s (added to the prediction).
        deadline_margin: Part of the period reserved for sending and logging, s.
        warmup_solves: Solves on the first state before the thrust is unlocked.
        connect_timeout: Longest connection (TOC and parameter download), s.
        first_state_timeout: Longest wait for the first logged state, s.
        thrust_preset: Thrust map (``None``: ``calibrated`` with a vehicle profile, else ``fw_2025_09``).
        setpoint: Plan -> setpoint options (look-ahead, clips).
        adaptation: Online thrust correction.
        hover_gains: The hover controller used for fallbacks and safe landings.
        fsync_every: Flight-log records between two fsyncs.
        final_zero_time: Zero setpoints keep going out (every 0.1 s) this long after the motors are off,
            s. The firmware counts the vehicle as flying until 2 s after the last motor thrust
            (``supervisor.c`` IS_FLYING_HYSTERESIS_THRESHOLD); a setpoint older than 0.5 s while it
            is "flying" levels it out, older than 2 s locks the supervisor until reboot
            (crazyflie.md). Closing the link sooner than 2 s after motors off leaves a locked vehicle.
        max_duration: Hard limit of the whole flight, s (then motors off).
        reference_speed: After the take-off the reference moves from the take-off point to the target
            along a straight line at this speed, m/s, node by node over the horizon (``None``: a step,
            as the seed's task). A step makes the first solves after it long (IPOPT, warm-started for
            the old reference: 90-370 ms at N = 20 for dc, against 20-40 ms), and flying on plans that
            old overshoots.
        thrust_headroom: The OCP's motor-speed bound is lowered so that four motors at the bound give
            the thrust map's largest force (command 60000) divided by this (crazyflie.md: the clamp
            caps the collective thrust at about 0.44 N with fw >= 2025.09, "a limit the controller must
            respect when commanding through this path"); the headroom leaves room for the online
            correction. ``None`` keeps the configured bound.
        box_projection: Clip the (predicted) body velocity and rates handed to the NMPC into this
            fraction of the OCP's bounds (``None``: no clipping). The firmware's attitude loop easily
            turns faster than the OCP's 0.5 rad/s rate bound; from such a state a hard-constrained
            plan must brake the rates within one interval with violent motor-speed differences (and a
            collapsed collective thrust), and near the bound IPOPT needs 50-100 iterations.
        motor_time_constant: First-order lag of each rotor force assumed by the delay compensation, s
            (model.md: 0.07-0.15 s; rotorpy 0.072 s; 0 = none).
        gil_switch_interval: ``sys.setswitchinterval`` during the flight, s (restored after; ``None``
            leaves it). CasADi releases the GIL while it solves but takes it back many times per
            solve; with cflib's threads running, each take-back can wait for Python's 5 ms switch
            interval. Measured (dms, N = 20, IPOPT, cflib logging at 100 Hz, a loaded 2-core machine):
            median step 88-117 ms at 5 ms, 47-49 ms at 0.2 ms, against 38-50 ms without cflib.
    """

    rate_hz: float = 20.0
    takeoff_height: float | None = None
    hold_time: float = 1.0
    takeoff_tol: float = 0.1
    takeoff_timeout: float = 8.0
    task_timeout: float = 15.0
    land_timeout: float = 10.0
    land_speed: float = 0.3
    land_cut_height: float = 0.05
    geofence_margin: float = 0.3
    stale_after: float = 0.2
    battery_min: float = 3.1
    max_plan_age: float = 0.5
    max_hover_time: float = 1.0
    blind_land_time: float = 2.0
    delay_compensation: bool = True
    link_latency: float = 0.0
    deadline_margin: float = 0.003
    warmup_solves: int = 3
    connect_timeout: float = 10.0
    first_state_timeout: float = 3.0
    thrust_preset: ThrustMapPreset | None = None
    setpoint: SetpointOptions = field(default_factory=SetpointOptions)
    adaptation: AdaptationOptions = field(default_factory=AdaptationOptions)
    hover_gains: HoverGains = field(default_factory=lambda: HoverGains(ki_z=0.5))
    fsync_every: int = 10
    final_zero_time: float = 2.5
    max_duration: float = 120.0
    gil_switch_interval: float | None = 0.0002
    reference_speed: float | None = 0.5
    thrust_headroom: float | None = 1.05
    box_projection: float | None = 0.8
    motor_time_constant: float = 0.07

    def __post_init__(self) -> None:
        bp = self.box_projection
        if bp is not None and not (isinstance(bp, (int, float)) and 0 < bp <= 1):
            raise ConfigError(f"flight box_projection = {bp!r} must be in (0, 1] or None")
        rs = self.reference_speed
        if rs is not None and not (isinstance(rs, (int, float)) and math.isfinite(rs) and rs > 0):
            raise ConfigError(f"flight reference_speed = {rs!r} m/s must be positive or None")
        r = self.rate_hz
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or not 1.0 <= r <= 500.0:
            raise ConfigError(f"flight rate_hz = {r!r} must be in 1..500 Hz (the firmware's watchdog wants >= 2 Hz)")
        if self.takeoff_height is not None and not (math.isfinite(self.takeoff_height) and self.takeoff_height > 0):
            raise ConfigError(f"flight takeoff_height = {self.takeoff_height!r} m must be positive")
        for name in ("land_speed", "connect_timeout", "first_state_timeout", "max_duration"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"flight {name} = {v!r} must be a positive number")
        for name in ("link_latency", "deadline_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"flight {name} = {v!r} must be a finite number >= 0")
        if self.deadline_margin >= 0.5 / self.rate_hz:
            raise ConfigError(f"flight deadline_margin = {self.deadline_margin!r} s must be below half the period")
        if not (
            isinstance(self.final_zero_time, (int, float))
            and math.isfinite(self.final_zero_time)
            and self.final_zero_time >= 0
        ):
            raise ConfigError(f"flight final_zero_time = {self.final_zero_time!r} s must be >= 0")
        for name in ("warmup_solves", "fsync_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"flight {name} = {v!r} must be an integer >= 0")
        gsi = self.gil_switch_interval
        if gsi is not None and not (isinstance(gsi, (int, float)) and math.isfinite(gsi) and 0 < gsi <= 0.1):
            raise ConfigError(f"flight gil_switch_interval = {gsi!r} s must be in (0, 0.1] or None")
        if self.thrust_preset is not None:
            try:
                object.__setattr__(self, "thrust_preset", ThrustMapPreset(self.thrust_preset))
            except ValueError:
                raise ConfigError(
                    f"flight thrust_preset = {self.thrust_preset!r} is unknown; allowed: "
                    f"{[p.value for p in ThrustMapPreset]}"
                ) from None
        self.supervisor_config(np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.0]))  # validates the rest

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def supervisor_config(
        self, position_min: np.ndarray, position_max: np.ndarray, tol: float = 0.05
    ) -> SupervisorConfig:
        """The supervisor's thresholds for an OCP box and a task tolerance."""
        return SupervisorConfig.from_box(
            position_min,
            position_max,
            self.geofence_margin,
            tol=tol,
            takeoff_tol=self.takeoff_tol,
            hold_time=self.hold_time,
            takeoff_timeout=self.takeoff_timeout,
            task_timeout=self.task_timeout,
            land_timeout=self.land_timeout,
            stale_after=self.stale_after,
            battery_min=self.battery_min,
            max_plan_age=self.max_plan_age,
            max_hover_time=self.max_hover_time,
            land_cut_height=self.land_cut_height,
            blind_land_time=self.blind_land_time,
        )


@dataclass(frozen=True)
class FlightResult:
    """What a flight did (also written as the log's summary record).

    Attributes:
        uri, method, task, log_path: What flew where, and its log.
        phase: Final phase (STOPPED unless the loop was cut short by an error).
        stop_reason: Why the motors stopped.
        transitions: Every phase change with its reason.
        reached: The task target was within the tolerance at some point; ``time_to_reach``: s after
            the take-off started.
        held: The vehicle stayed within the tolerance for the full hold time.
        hold_max_deviation: Largest deviation during the completed hold, m.
        deviation_at_land: Deviation from the target when the landing began, m.
        landed: A landing ended near the ground (or after a full blind descent) with the motors cut.
        link_lost: The link was lost.
        cycles: Control periods flown; ``duration``: s from take-off to motors off.
        solves, failures, overruns: Solver calls, failed solves, solves that missed their deadline.
        solve_ms: (median, p95, max) solve wall time, ms.
        sources: Count of each input source.
        thrust_correction: Final online thrust correction; ``thrust_map``: the map used.
        final_position: Last measured position, m.
    """

    uri: str
    method: str
    task: str
    log_path: Path
    phase: Phase
    stop_reason: str | None
    transitions: tuple[Transition, ...]
    reached: bool
    time_to_reach: float | None
    held: bool
    hold_max_deviation: float | None
    deviation_at_land: float | None
    landed: bool
    link_lost: bool
    cycles: int
    duration: float
    solves: int
    failures: int
    overruns: int
    solve_ms: tuple[float | None, float | None, float | None]
    sources: dict[str, int]
    thrust_correction: float
    thrust_map: str
    final_position: tuple[float, ...] | None

    @property
    def succeeded(self) -> bool:
        """Reached, held, landed, link intact."""
        return self.reached and self.held and self.landed and not self.link_lost

    @property
    def exit_code(self) -> int:
        """0: reached, held and landed; 1: stopped safely otherwise; 2: the link was lost."""
        if self.link_lost:
            return 2
        return 0 if self.succeeded else 1

    def summary(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "transitions"}
        d["transitions"] = [tr.to_dict() for tr in self.transitions]
        d["succeeded"] = self.succeeded
        d["exit_code"] = self.exit_code
        return d


@dataclass(frozen=True)
class Plan:
    """A solved plan anchored in time: node 0 applies at ``t0`` on the loop's clock."""

    t0: float
    x: np.ndarray
    u: np.ndarray
    h: float


def on_the_ground(x: np.ndarray) -> np.ndarray:
    """``x`` with the position kept at z >= 0 and, at z = 0, no downward velocity (the ground stops it;
    a state on the z = 0 bound that still descends would make every NLP infeasible)."""
    if x[2] > 0.0:
        return x
    x = x.copy()
    x[2] = 0.0
    R = rotation(x[STATE.q])
    v_world = R @ x[STATE.v]
    if v_world[2] < 0.0:
        v_world[2] = 0.0
        x[STATE.v] = R.T @ v_world
    return x


def flown_input(plan: Plan, tau: float, dynamics: Dynamics, options: SetpointOptions) -> np.ndarray:
    """The plan's input at ``tau`` with its collective replaced by the one the setpoint carries."""
    u = sample_inputs(plan.u, plan.h, tau + options.thrust_lookahead_s)
    if options.thrust_window_s <= 0:
        return u
    wanted = mean_thrust(plan.u, plan.h, tau + options.thrust_lookahead_s, options.thrust_window_s, dynamics)
    have = total_thrust(u, dynamics)
    if have <= 1e-9:
        return inputs_for_thrust(wanted, dynamics)
    ratio = wanted / have  # forces scale with the square of motor speeds
    return u * math.sqrt(ratio) if dynamics.input_model.value == "motor_speed_krpm" else u * ratio


class _Predictor:
    """Carries a measured state forward with the project's dynamics (RK4, steps of at most 5 ms) over
    the inputs sent, each rotor force passed through the first-order motor lag."""

    MAX_STEP = 0.005

    def __init__(
        self, dynamics: Dynamics, motor_time_constant: float = 0.0, setpoint_options: SetpointOptions | None = None
    ):
        self.dynamics = dynamics
        self.setpoint_options = setpoint_options or SetpointOptions()
        hs = ca.SX.sym("h")
        self._F = rk4(dynamics.f, hs, substeps=1, name="predict")
        self.tau = float(motor_time_constant)
        self._speed = dynamics.input_model.value == "motor_speed_krpm"
        self._ct = dynamics.params.thrust_coefficient
        self.history: deque[tuple[float, np.ndarray]] = deque(maxlen=400)  # (t sent, rotor forces N)

    def _forces(self, u: np.ndarray) -> np.ndarray:
        u = np.maximum(np.asarray(u, dtype=float), 0.0)
        return self._ct * u**2 if self._speed else u

    def _inputs(self, f: np.ndarray) -> np.ndarray:
        f = np.maximum(f, 0.0)
        return np.sqrt(f / self._ct) if self._speed else f

    def _lag(self, f: np.ndarray, target: np.ndarray, dt: float) -> np.ndarray:
        if self.tau <= 0:
            return target.copy()
        return target + (f - target) * math.exp(-dt / self.tau)

    def flown_input(self, plan: Plan, tau: float) -> np.ndarray:
        """The input the vehicle flies when the plan is sampled at ``tau``: the plan's motor-speed
        pattern (its torques), scaled to the collective actually sent (the window mean of
        :func:`~crazympc.setpoint.plan_to_setpoint`)."""
        return flown_input(plan, tau, self.dynamics, self.setpoint_options)

    def record(self, t: float, u: np.ndarray) -> None:
        self.history.append((t, self._forces(u)))

    def predict(self, x: np.ndarray, t_from: float, t_to: float, plan: Plan | None = None) -> np.ndarray:
        """The state ``x`` measured at ``t_from`` carried to ``t_to``: with the inputs sent (each held
        until the next), and after the last one with the inputs of ``plan`` (the one being flown,
        which keeps being sampled until a new plan takes over), else the last input held."""
        if t_to <= t_from or not self.history:
            return x.copy()
        hist = list(self.history)
        # the rotor forces at t_from: the commands so far through the motor lag
        f = hist[0][1].copy()
        for (ta, fa), (tb, _) in zip(hist, [*hist[1:], (t_from, None)], strict=True):
            a, b = ta, min(tb, t_from)
            if b > a:
                f = self._lag(f, fa, b - a)
            if tb >= t_from:
                break
        pieces: list[tuple[float, float, np.ndarray]] = []  # commanded forces per piece
        times = [h[0] for h in hist]
        idx = int(np.searchsorted(times, t_from, side="right")) - 1
        t = t_from
        fc = hist[max(idx, 0)][1]
        for tk, fk in hist[idx + 1 :]:
            if tk >= t_to:
                break
            if tk > t:
                pieces.append((t, tk, fc))
                t = tk
            fc = fk
        if plan is not None and t < t_to:
            # from the last input sent on, the loop keeps sampling the current plan (node by node)
            k = math.floor(max(t - plan.t0, 0.0) / plan.h + 1e-9)
            while t < t_to:
                t_edge = max(min(plan.t0 + (k + 1) * plan.h, t_to), t + 1e-6)
                pieces.append((t, min(t_edge, t_to), self._forces(self.flown_input(plan, t - plan.t0))))
                t = t_edge
                k += 1
        else:
            pieces.append((t, t_to, fc))
        xk = np.asarray(x, dtype=float).copy()
        for a, b, fc in pieces:
            span = b - a
            if span <= 0:
                continue
            n = max(1, math.ceil(span / self.MAX_STEP - 1e-9))
            dt = span / n
            for _ in range(n):
                f_mid = self._lag(f, fc, dt / 2)  # the force at the middle of the step
                xk = np.asarray(self._F(xk, self._inputs(f_mid), dt)).ravel()
                f = self._lag(f, fc, dt)
            q = xk[STATE.q]
            xk[STATE.q] = q / np.linalg.norm(q)
        return on_the_ground(xk)


@dataclass
class _SolveOutcome:
    fresh: bool
    reason: str
    step: Any = None
    x_pred: np.ndarray | None = None
    horizon: float | None = None
    solve_s: float | None = None
    late: bool = False


@dataclass
class _Job:
    """One controller step: launched at ``t_launch`` for a plan starting at ``t0``."""

    t_launch: float
    t0: float
    x_pred: np.ndarray
    horizon: float
    future: concurrent.futures.Future | None = None
    step: Any = None
    t_done: float | None = None
    wall: float | None = None


class _SolveRunner:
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
        self.job: _Job | None = None

    @property
    def busy(self) -> bool:
        return self.job is not None

    def launch(self, x_pred: np.ndarray, x_ref: np.ndarray, t0: float, horizon: float) -> None:
        job = _Job(self.clock.now(), t0, x_pred, horizon)
        self.job = job
        if self.synchronous:
            self._run(job, x_ref)
        else:
            assert self._pool is not None
            job.future = self._pool.submit(self._run, job, x_ref)

    def _run(self, job: _Job, x_ref: np.ndarray) -> None:
        w0 = time.perf_counter()
        step = self.controller.step(job.x_pred, x_ref)
        job.wall = time.perf_counter() - w0
        job.step = step
        if self.synchronous:
            # simulated time: the result exists once the solve's simulated cost has elapsed
            cost_fn = getattr(self.clock, "solve_cost", None)
            cost = float(cost_fn(step, job.wall)) if cost_fn is not None else 0.0
            job.t_done = job.t_launch + max(cost, 0.0)
        else:
            job.t_done = self.clock.now()

    def collect(self, deadline: float) -> _Job | None:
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


def resolve_thrust_map(dynamics: Dynamics, preset: ThrustMapPreset | None, profile: VehicleProfile | None) -> ThrustMap:
    """The thrust map of a flight: a profile's ``calibrated`` map unless a firmware preset is asked for.

    Raises:
        ConfigError: ``calibrated`` asked for without a profile.
    """
    if preset is None:
        preset = ThrustMapPreset.CALIBRATED if profile is not None else ThrustMapPreset.FW_2025_09
    if preset is ThrustMapPreset.CALIBRATED:
        if profile is None:
            raise ConfigError("thrust map 'calibrated' needs a vehicle profile: run `crazympc calibrate URI` first")
        return ThrustMap.calibrated(profile.hover_command, dynamics.params.mass, dynamics.params.gravity)
    return ThrustMap(preset)


def reachable_input(dynamics: Dynamics, thrust_map: ThrustMap, headroom: float = 1.0) -> float:
    """The per-motor input (krpm or N) at which four motors give ``thrust_map.max_force / headroom``."""
    per_motor = thrust_map.max_force / headroom / 4.0
    if dynamics.input_model.value == "motor_speed_krpm":
        return math.sqrt(per_motor / dynamics.params.thrust_coefficient)
    return per_motor


def flight_config(cfg: RunConfig, dynamics: Dynamics, thrust_map: ThrustMap, headroom: float) -> RunConfig:
    """``cfg`` with ``ocp.u_max`` lowered to what the thrust map can deliver (unchanged if already lower).

    Raises:
        ConfigError: the reachable input does not exceed the hover input (the vehicle cannot climb).
    """
    if not (isinstance(headroom, (int, float)) and math.isfinite(headroom) and headroom >= 1.0):
        raise ConfigError(f"flight thrust_headroom = {headroom!r} must be a number >= 1")
    reach = reachable_input(dynamics, thrust_map, headroom)
    configured = float(dynamics.u_max[0]) if cfg.ocp.u_max is None else float(cfg.ocp.u_max)
    if reach >= configured:
        return cfg
    hover = float(dynamics.hover_input()[0])
    if reach <= hover * 1.02:
        raise ConfigError(
            f"thrust map {thrust_map.describe()} reaches at most {thrust_map.max_force:.3f} N: "
            f"not enough to climb with the model's weight "
            f"{dynamics.params.mass * dynamics.params.gravity:.3f} N"
        )
    return dataclasses.replace(cfg, ocp=dataclasses.replace(cfg.ocp, u_max=round(reach, 4)))


def default_log_path(cfg: RunConfig, folder: str | Path = "flights") -> Path:
    """``<folder>/<UTC time>_<method>_<task>.jsonl``."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(folder) / f"{stamp}_{cfg.method.value}_{cfg.task_name}.jsonl"


def fly(
    uri: str | None,
    cfg: RunConfig,
    options: FlightOptions | None = None,
    *,
    log_path: str | Path | None = None,
    profile: VehicleProfile | None = None,
    controller: Controller | None = None,
    link: Link | None = None,
    cache_dir: str | Path | None = None,
) -> FlightResult:
    """Fly the configured task on the Crazyflie at ``uri`` (or over ``link``).

    Args:
        uri: cflib URI (ignored when ``link`` is given).
        cfg: The run configuration (method, preset, task, OCP, solver): the controller is built from
            it unless ``controller`` is given; the task's target, tolerance and start height are used.
        options: :class:`FlightOptions`.
        log_path: The flight log (default :func:`default_log_path`).
        profile: The vehicle's calibration (selects the ``calibrated`` thrust map).
        controller: A controller to use instead of building one (duck-typed, see :class:`Controller`).
        link: A link to use instead of :class:`~crazympc.crazyflie.link.CflibLink` (e.g. a
            :class:`~crazympc.crazyflie.simlink.SimulatedLink`).
        cache_dir: cflib's TOC cache folder.

    Returns:
        The :class:`FlightResult` (also the log's summary). Safety events end in a landing and a
        result, not an exception.

    Raises:
        LinkError: the connection failed or no state arrived (nothing was flown).
        ConfigError: invalid options, a thrust map without its profile, or a vehicle outside the geofence.
    """
    from crazympc.runner import build_controller, build_dynamics, build_ocp, build_transcription

    opts = options or FlightOptions()
    dynamics = build_dynamics(cfg)
    thrust_map = resolve_thrust_map(dynamics, opts.thrust_preset, profile)
    if opts.thrust_headroom is not None:
        cfg = flight_config(cfg, dynamics, thrust_map, opts.thrust_headroom)
    ocp = build_ocp(cfg, dynamics)
    if controller is None:
        controller = build_controller(cfg, build_transcription(cfg).transcribe(ocp))
    if link is None:
        if not uri:
            raise ConfigError("fly needs a URI or a link")
        link = CflibLink(uri, cache_dir=cache_dir)
    path = Path(log_path) if log_path is not None else default_log_path(cfg)
    writer = FlightLogWriter(path, fsync_every=max(opts.fsync_every, 1))
    loop = _FlightLoop(cfg, opts, dynamics, ocp.x_min, ocp.x_max, controller, thrust_map, link, writer, profile)
    switch = sys.getswitchinterval()
    if opts.gil_switch_interval is not None:
        sys.setswitchinterval(opts.gil_switch_interval)
    previous_handler = install_sigint_counter(loop.on_sigint)
    try:
        loop.write_header()
        try:
            link.connect(opts.connect_timeout)
        except KeyboardInterrupt:  # only outside the main thread's handler
            raise LinkError(f"connecting to {link.uri} interrupted by Ctrl-C") from None
        try:
            return loop.run()
        except CrazyMpcError as exc:
            writer.write({"type": "error", "message": str(exc)}, sync=True)
            raise
    except LinkError as exc:
        if writer.records <= 1:
            writer.write({"type": "error", "message": str(exc)}, sync=True)
        raise
    finally:
        loop.shutdown()
        try:
            link.close(5.0)
        finally:
            writer.close()
            sys.setswitchinterval(switch)
            restore_sigint(previous_handler)


class _FlightLoop:
    def __init__(
        self,
        cfg: RunConfig,
        opts: FlightOptions,
        dynamics: Dynamics,
        x_min: np.ndarray,
        x_max: np.ndarray,
        controller: Controller,
        thrust_map: ThrustMap,
        link: Link,
        writer: FlightLogWriter,
        profile: VehicleProfile | None,
    ):
        self.cfg, self.opts, self.dynamics = cfg, opts, dynamics
        x_min, x_max = np.asarray(x_min, float), np.asarray(x_max, float)
        self.pos_min, self.pos_max = x_min[STATE.p], x_max[STATE.p]
        # the projection box: a fraction of the velocity and rate bounds, nothing else
        self.x_lo, self.x_hi = np.full(STATE.size, -np.inf), np.full(STATE.size, np.inf)
        for sl in (STATE.v, STATE.w):
            frac = 1.0 if opts.box_projection is None else opts.box_projection
            self.x_lo[sl], self.x_hi[sl] = frac * x_min[sl], frac * x_max[sl]
        self.controller, self.thrust_map, self.link, self.writer = controller, thrust_map, link, writer
        self.profile = profile
        self.clock: Clock = link.clock
        self.h = float(controller.nlp.h)
        self.N = int(getattr(controller.nlp, "N", 20))
        self.period = opts.period
        self.mass, self.gravity = dynamics.params.mass, dynamics.params.gravity
        self.supervisor = Supervisor(opts.supervisor_config(self.pos_min, self.pos_max, cfg.task.tol))
        self.adaptation = ThrustAdaptation(self.mass, self.gravity, opts.adaptation)
        self.hover = HoverController(self.mass, self.gravity, opts.hover_gains)
        self.predictor = _Predictor(dynamics, opts.motor_time_constant, opts.setpoint)
        self.runner = _SolveRunner(controller, self.clock)
        self.plan: Plan | None = None
        self.warmup_step: Any = None
        self.interrupts = 0
        self.latency = 0.5 * self.period  # expected solve duration, s (from the recent solves once measured)
        self.durations: deque[float] = deque(maxlen=10)
        self.k = 0
        self.target = np.asarray(cfg.task.target, dtype=float)
        self.takeoff_point = np.zeros(3)
        self.land_start: tuple[float, np.ndarray] | None = None
        self.track_ramp: tuple[float, float, np.ndarray] | None = None  # t start, t end, start point
        self.hover_point: np.ndarray | None = None
        self.t_start = 0.0
        self.t_takeoff: float | None = None
        self.solve_times: list[float] = []
        self.failures = 0
        self.overruns = 0
        self.sources: dict[str, int] = {}
        self.hold_devs: list[float] = []
        self.deviation_at_land: float | None = None
        self.last_valid: np.ndarray | None = None
        self._last_hover_t: float | None = None

    # ---- the whole flight ------------------------------------------------------------------------

    def run(self) -> FlightResult:
        opts, clock, sup = self.opts, self.clock, self.supervisor
        self.t_start = clock.now()
        try:
            first = self._wait_first_state()
            self._prepare(first)
            if self.interrupts:
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            sup.stop(clock.now(), "Ctrl-C before take-off")
            self._write_event_cycle(clock.now(), list(sup.transitions))
            return self._finish()
        self.writer.write(
            {
                "type": "start",
                "t": clock.now() - self.t_start,
                "first_state": first.x,
                "takeoff_point": self.takeoff_point,
                "target": self.target,
                "latency_est": self.latency,
            },
            sync=True,
        )
        self.link.send_setpoint(Setpoint.zero())  # unlocks the thrust (crazyflie.md)
        t = clock.now()
        sup.start(t, f"take-off to {np.round(self.takeoff_point, 3).tolist()} m")
        self.t_takeoff = t
        if self.warmup_step is not None:
            self._accept(self.warmup_step, t)  # anchored at the take-off: the vehicle is still where it was
        self.adaptation.reset()
        self.hover.reset()
        pending_transitions: list[Transition] = [sup.transitions[-1]]
        t_next = t
        while sup.phase is not Phase.STOPPED:
            try:
                self._cycle(clock.now(), pending_transitions)
            except KeyboardInterrupt:
                self.interrupts += 1
                logger.warning("Ctrl-C (%d)", self.interrupts)
            pending_transitions = []
            if sup.phase is Phase.STOPPED:
                break
            if clock.now() - t > opts.max_duration:
                tr = sup.stop(clock.now(), f"flight exceeded max_duration {opts.max_duration:g} s: motors off")
                if tr is not None:
                    self._write_event_cycle(clock.now(), [tr])
                break
            t_next += self.period
            now = clock.now()
            if t_next < now - self.period:
                t_next = now  # the loop fell behind (a long stall): do not burst to catch up
            try:
                clock.sleep_until(t_next)
            except KeyboardInterrupt:
                self.interrupts += 1
                logger.warning("Ctrl-C (%d)", self.interrupts)
        self._motors_off()
        return self._finish()

    def _wait_first_state(self) -> StateSample:
        clock, link = self.clock, self.link
        deadline = clock.now() + self.opts.first_state_timeout
        while True:
            s = link.latest_state()
            if s is not None and np.isfinite(s.x).all():
                return s
            if link.lost is not None:
                raise LinkError(f"link lost before the first state: {link.lost}")
            if clock.now() > deadline:
                raise LinkError(
                    f"no state from {link.uri} within {self.opts.first_state_timeout:g} s "
                    "(is logging of stateEstimateZ possible?)"
                )
            clock.sleep_until(clock.now() + 0.01)

    def _prepare(self, first: StateSample) -> None:
        x0 = first.x
        p0 = x0[STATE.p]
        cfg_sup = self.supervisor.config
        if np.any(p0 < np.asarray(cfg_sup.geofence_min)) or np.any(p0 > np.asarray(cfg_sup.geofence_max)):
            raise ConfigError(
                f"the vehicle is at {np.round(p0, 3).tolist()} m, outside the geofence "
                f"[{list(cfg_sup.geofence_min)}, {list(cfg_sup.geofence_max)}]: not taking off"
            )
        height = self.opts.takeoff_height
        if height is None:
            start_z = float(self.cfg.task.start[2])
            height = start_z if start_z >= 0.1 else 0.3
        self.takeoff_point = np.array([p0[0], p0[1], max(p0[2], 0.0) + height])
        for name, point in (("take-off point", self.takeoff_point), ("target", self.target)):
            if np.any(point[:3] < self.pos_min) or np.any(point[:3] > self.pos_max):
                raise ConfigError(
                    f"the {name} {np.round(point, 3).tolist()} m is outside the OCP box "
                    f"[{self.pos_min.tolist()}, {self.pos_max.tolist()}] m"
                )
        times = []
        x_ref = hover_state(self.takeoff_point)
        for _ in range(self.opts.warmup_solves):  # warm starts; the last plan is the first one flown
            t0 = time.perf_counter()
            self.warmup_step = self.controller.step(x0, x_ref)
            times.append(time.perf_counter() - t0)
        if times and not self.runner.synchronous:
            self.latency = float(min(np.median(times), 5.0 * self.period))
        elif self.runner.synchronous:
            self.latency = 0.0

    # ---- one period --------------------------------------------------------------------------------

    def _phase_target(self) -> np.ndarray:
        ph = self.supervisor.phase
        if ph is Phase.TAKEOFF:
            return self.takeoff_point
        if ph is Phase.LAND and self.land_start is not None:
            p = self.land_start[1]
            return np.array([p[0], p[1], 0.0])
        return self.target

    def _cycle(self, t: float, transitions: list[Transition]) -> None:
        sup, link = self.supervisor, self.link
        sample = link.latest_state()
        battery = link.latest_battery()
        x_meas = None if sample is None else sample.x
        age = None if sample is None else max(t - sample.t, 0.0)
        valid = x_meas is not None and bool(np.isfinite(x_meas).all())
        if valid:
            self.last_valid = x_meas[STATE.p].copy()
        dev = float(np.linalg.norm(x_meas[STATE.p] - self._phase_target())) if valid else math.inf
        obs = Observation(t, x_meas, age, None if battery is None else battery.voltage, link.lost, self.interrupts, dev)
        n_before = len(sup.transitions)
        sup.check(obs)
        transitions = transitions + sup.transitions[n_before:]
        self._after_transitions(t, transitions, x_meas if valid else None)
        record: dict[str, Any] = {
            "type": "cycle",
            "k": self.k,
            "t": t - self.t_start,
            "x_meas": x_meas,
            "state_age": age,
            "battery": None if battery is None else battery.voltage,
            "deviation": dev,
        }
        if sup.phase is Phase.STOPPED:
            self._send_zero(record)
            self._log(record, transitions, InputMode.MOTORS_OFF)
            return
        if valid and sup.phase is Phase.HOLD:
            self.hold_devs.append(dev)
        elif sup.phase is Phase.TRACK:
            self.hold_devs = []
        ph, land_mode = sup.phase, sup.land_mode
        outcome: _SolveOutcome | None = None
        if ph in (Phase.TAKEOFF, Phase.TRACK, Phase.HOLD) or (ph is Phase.LAND and land_mode is LandMode.NMPC):
            if valid:
                outcome = self._solve(t, sample, self._reference(t))
                plan_age = None if self.plan is None else self.clock.now() - self.plan.t0
                n_before = len(sup.transitions)
                mode = sup.choose_input(self.clock.now(), outcome.fresh, outcome.reason, plan_age)
                new = sup.transitions[n_before:]
                if new:
                    transitions = transitions + new
                    self._after_transitions(t, new, x_meas)
            else:
                mode = InputMode.BLIND_LAND  # unreachable: an invalid state makes the supervisor land blind
        elif ph is Phase.LAND and land_mode is LandMode.SAFE:
            mode = InputMode.SAFE_LAND
        else:
            mode = InputMode.BLIND_LAND
        if mode is InputMode.HOVER and self.hover_point is None and valid:
            self.hover_point = x_meas[STATE.p].copy()
        elif mode is not InputMode.HOVER:
            self.hover_point = None
        sp, u_model, force, extra = self._setpoint(mode, t, x_meas if valid else None)
        link.send_setpoint(sp)
        t_sent = self.clock.now()
        self.predictor.record(t_sent, u_model)
        commanded = self.thrust_map.force(sp.thrust)
        if valid and sample is not None and ph is not Phase.LAND:
            R = rotation(x_meas[STATE.q])
            self.adaptation.update(sample.t, float(x_meas[2]), float(sample.v_world[2]), float(R[2, 2]), commanded)
        record.update(extra)
        record.update(
            {
                "setpoint": sp.to_dict(),
                "force_planned": force,
                "force_commanded": commanded,
                "thrust_correction": self.adaptation.correction,
                "thrust_estimate": self.adaptation.estimate,
                "latency_est": self.latency,
                "target": self._phase_target(),
            }
        )
        if outcome is not None:
            step = outcome.step
            sol = getattr(step, "solution", None) if step is not None else None
            record.update(
                {
                    "x_pred": outcome.x_pred,
                    "pred_horizon": outcome.horizon,
                    "solve_s": outcome.solve_s,
                    "late": outcome.late,
                    "solve_note": outcome.reason,
                    "solver_success": None if sol is None else bool(getattr(sol, "success", False)),
                    "solver_status": None if sol is None else str(getattr(sol, "status", "")),
                    "solver_iterations": None if sol is None else getattr(sol, "iterations", None),
                    "solver_time_s": None if step is None else getattr(step, "t_solver", None),
                    "solver_calls": None if step is None else getattr(step, "solves", None),
                    "plan_u0": None if sol is None else np.asarray(sol.u)[0],
                    "plan_x1": None if sol is None else np.asarray(sol.x)[1],
                }
            )
        self._log(record, transitions, mode)

    def _reference(self, t: float) -> np.ndarray:
        """The NMPC reference for the plan starting at ``t + latency``: a state, or one per node."""
        ph = self.supervisor.phase
        t0 = t + self.latency
        times = t0 + self.h * np.arange(self.N + 1)
        if ph is Phase.TAKEOFF:
            return hover_state(self.takeoff_point)
        if ph is Phase.LAND and self.land_start is not None:
            t_land, p = self.land_start
            ref = np.tile(hover_state(p), (self.N + 1, 1))
            z = np.maximum(p[2] - self.opts.land_speed * (times - t_land), 0.0)
            ref[:, 2] = z
            ref[:, 9] = np.where(z > 0.0, -self.opts.land_speed, 0.0)
            return ref
        if self.track_ramp is not None and times[0] < self.track_ramp[1]:
            # on the way from the take-off point to the target at reference_speed (level: body = world)
            t_a, t_b, p_a = self.track_ramp
            frac = np.clip((times - t_a) / (t_b - t_a), 0.0, 1.0)
            ref = np.tile(hover_state(self.target), (self.N + 1, 1))
            ref[:, STATE.p] = p_a + frac[:, None] * (self.target - p_a)
            moving = (times < t_b)[:, None]
            ref[:, STATE.v] = np.where(moving, (self.target - p_a) / (t_b - t_a), 0.0)
            return ref
        return hover_state(self.target)

    def _after_transitions(self, t: float, transitions: list[Transition], x: np.ndarray | None) -> None:
        for tr in transitions:
            logger.info("%.2f s: %s -> %s: %s", t - self.t_start, tr.source.value, tr.target.value, tr.reason)
            if tr.source is Phase.TAKEOFF and tr.target is Phase.TRACK and self.opts.reference_speed is not None:
                distance = float(np.linalg.norm(self.target - self.takeoff_point))
                if distance > 1e-6:
                    self.track_ramp = (t, t + distance / self.opts.reference_speed, self.takeoff_point.copy())
            if tr.target is not Phase.LAND:
                continue
            if tr.source is not Phase.LAND or tr.land_mode is not LandMode.NMPC:
                # a landing (or its escalation) descends from where the vehicle is now
                p = (
                    x[STATE.p].copy()
                    if x is not None
                    else (self.last_valid.copy() if self.last_valid is not None else self.takeoff_point.copy())
                )
                self.land_start = (t, p)
                self.hover.reset()
            if tr.source is Phase.HOLD and x is not None:
                self.deviation_at_land = float(np.linalg.norm(x[STATE.p] - self.target))

    # ---- solving -----------------------------------------------------------------------------------

    def _launch(self, sample: StateSample, x_ref: np.ndarray) -> None:
        """Predict the state to when the new plan will take effect and start solving from it."""
        opts = self.opts
        now = self.clock.now()
        t0 = now + self.latency
        t_state = sample.t - opts.link_latency
        x_meas = sample.x
        on_ground = x_meas[2] < opts.land_cut_height and self.supervisor.phase is Phase.TAKEOFF
        if opts.delay_compensation and not on_ground:
            x_pred = self.predictor.predict(x_meas, t_state, t0, self.plan)
        else:
            x_pred = x_meas.copy()
        x_pred = on_the_ground(x_pred)
        if opts.box_projection is not None:
            x_pred = np.clip(x_pred, self.x_lo, self.x_hi)
        self.runner.launch(x_pred, x_ref, t0, t0 - t_state)

    def _solve(self, t: float, sample: StateSample, x_ref: np.ndarray) -> _SolveOutcome:
        """This period's solve, with a deadline at the end of the period.

        A solve still running from an earlier period is waited for first (its plan, if it succeeded,
        becomes the fallback); then a new solve starts from the latest state. A solve that misses the
        deadline keeps running and is collected in a later period.
        """
        runner = self.runner
        deadline = t + self.period - self.opts.deadline_margin
        late: _Job | None = None
        if runner.busy:
            late = runner.collect(deadline)
            if late is None:
                return _SolveOutcome(False, "the previous solve is still running")
            self._finish_job(late)
            latest = self.link.latest_state()
            if latest is not None and np.isfinite(latest.x).all():
                sample = latest
        self._launch(sample, x_ref)
        job = runner.collect(deadline)
        if job is None:
            self.overruns += 1
            if late is not None:
                ok = _succeeded(late.step)
                reason = (
                    "late solution (missed its deadline): its plan is the fallback"
                    if ok
                    else f"late solve failed: {_status(late.step)}"
                )
                return _SolveOutcome(False, reason, late.step, late.x_pred, late.horizon, late.wall, late=True)
            return _SolveOutcome(False, f"solve missed its deadline ({1e3 * self.period:.0f} ms period)", late=True)
        ok = self._finish_job(job)
        out = _SolveOutcome(ok, "", job.step, job.x_pred, job.horizon, job.wall)
        if not ok:
            out.reason = f"solver failure: {_status(job.step)}"
        return out

    def _finish_job(self, job: _Job) -> bool:
        """Account for a finished job; keep its plan if it succeeded."""
        duration = (job.t_done if job.t_done is not None else self.clock.now()) - job.t_launch
        # the 80th percentile of the last ten: a solver that slows down is not underestimated for long
        self.durations.append(min(duration, 5.0 * self.period))
        self.latency = float(np.percentile(self.durations, 80))
        self.solve_times.append(job.wall if job.wall is not None else duration)
        if self._accept(job.step, job.t0):
            return True
        self.failures += 1
        return False

    def _accept(self, step: Any, t0: float) -> bool:
        if not _succeeded(step):
            return False
        sol = step.solution
        x, u = np.asarray(sol.x, dtype=float), np.asarray(sol.u, dtype=float)
        if not (np.isfinite(x).all() and np.isfinite(u).all()):
            return False
        self.plan = Plan(t0, x, u, self.h)
        return True

    # ---- setpoints ----------------------------------------------------------------------------------

    def _setpoint(
        self, mode: InputMode, t: float, x: np.ndarray | None
    ) -> tuple[Setpoint, np.ndarray, float, dict[str, Any]]:
        c = self.adaptation.correction
        sopts = self.opts.setpoint
        if mode in (InputMode.SOLUTION, InputMode.PREVIOUS_PLAN) and self.plan is not None:
            plan = self.plan
            tau = max(self.clock.now() - plan.t0, 0.0)
            ps = plan_to_setpoint(plan.x, plan.u, plan.h, self.dynamics, self.thrust_map, sopts, t=tau, thrust_scale=c)
            return ps.setpoint, flown_input(plan, tau, self.dynamics, sopts), ps.total_force, {"plan_tau": tau}
        if mode in (InputMode.HOVER, InputMode.SAFE_LAND) and x is not None:
            dt = 0.0 if self._last_hover_t is None else min(t - self._last_hover_t, 0.1)
            self._last_hover_t = t
            if mode is InputMode.HOVER:
                p_ref = self.hover_point if self.hover_point is not None else x[STATE.p]
                cmd = self.hover.update(x, p_ref, dt)
            else:
                t_land, p = self.land_start if self.land_start is not None else (t, x[STATE.p])
                z_ref = p[2] - self.opts.land_speed * (t - t_land)
                v_ref = np.array([0.0, 0.0, -self.opts.land_speed if z_ref > 0 else 0.0])
                cmd = self.hover.update(x, np.array([p[0], p[1], max(z_ref, -0.2)]), dt, v_ref=v_ref)
            sp = attitude_setpoint(cmd.roll, cmd.pitch, cmd.psi_dot, c * cmd.total_force, self.thrust_map, sopts)
            return sp, inputs_for_thrust(cmd.total_force, self.dynamics), cmd.total_force, {}
        if mode is InputMode.MOTORS_OFF:
            return Setpoint.zero(), np.zeros(4), 0.0, {}
        # blind: level, thrust ramped from 95 % to 85 % of the model's weight over the blind descent
        t_land = self.land_start[0] if self.land_start is not None else t
        frac = min(max((t - t_land) / self.supervisor.config.blind_land_time, 0.0), 1.0)
        force = self.mass * self.gravity * (0.95 - 0.10 * frac)
        sp = attitude_setpoint(0.0, 0.0, 0.0, c * force, self.thrust_map, sopts)
        return sp, inputs_for_thrust(force, self.dynamics), force, {}

    def _send_zero(self, record: dict[str, Any]) -> None:
        self.link.send_setpoint(Setpoint.zero())
        record.update(
            {
                "setpoint": Setpoint.zero().to_dict(),
                "force_planned": 0.0,
                "force_commanded": 0.0,
                "thrust_correction": self.adaptation.correction,
                "target": self._phase_target(),
            }
        )

    def _motors_off(self) -> None:
        if self.link.lost is not None:
            return
        send_zero_setpoints(self.link, self.opts.final_zero_time)

    # ---- logging and the result ----------------------------------------------------------------------

    def _log(self, record: dict[str, Any], transitions: list[Transition], mode: InputMode) -> None:
        sup = self.supervisor
        self.sources[mode.value] = self.sources.get(mode.value, 0) + 1
        events = [e for e in sup.events if e.t >= record["t"] + self.t_start - 1e-9]
        record.update(
            {
                "phase": sup.phase.value,
                "land_mode": None if sup.land_mode is None else sup.land_mode.value,
                "source": mode.value,
                "transitions": [tr.to_dict() for tr in transitions],
                "events": [e.to_dict() for e in events],
            }
        )
        self.writer.write(record, sync=bool(transitions or events))
        self.k += 1

    def _write_event_cycle(self, t: float, transitions: list[Transition]) -> None:
        record: dict[str, Any] = {"type": "cycle", "k": self.k, "t": t - self.t_start, "x_meas": None}
        self._send_zero(record)
        self._log(record, transitions, InputMode.MOTORS_OFF)

    def write_header(self) -> None:
        cfg, sup = self.cfg, self.supervisor.config
        self.writer.write(
            {
                "type": "header",
                "format": 1,
                "uri": self.link.uri,
                "method": cfg.method.value,
                "task": cfg.task_name,
                "preset": cfg.preset,
                "config": cfg.to_dict(),
                "config_hash": cfg.digest(),
                "options": dataclasses.asdict(self.opts),
                "rate_hz": self.opts.rate_hz,
                "h": self.h,
                "N": self.N,
                "thrust_map": dataclasses.asdict(self.thrust_map),
                "thrust_map_text": self.thrust_map.describe(),
                "profile": None if self.profile is None else self.profile.to_dict(),
                "target": self.target,
                "tol": cfg.task.tol,
                "geofence_min": sup.geofence_min,
                "geofence_max": sup.geofence_max,
                "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                "provenance": provenance(),
            },
            sync=True,
        )

    def _finish(self) -> FlightResult:
        sup = self.supervisor
        trs = tuple(sup.transitions)
        landed = sup.landed
        lost = any(tr.reason.startswith("link lost") for tr in trs)
        ms = 1e3 * np.asarray(self.solve_times) if self.solve_times else np.array([])
        stats = (
            (None, None, None)
            if not len(ms)
            else (float(np.median(ms)), float(np.percentile(ms, 95)), float(np.max(ms)))
        )
        last = self.link.latest_state()
        reach = None if sup.reached_at is None or self.t_takeoff is None else sup.reached_at - self.t_takeoff
        t_end = self.clock.now()
        res = FlightResult(
            uri=self.link.uri,
            method=self.cfg.method.value,
            task=self.cfg.task_name,
            log_path=self.writer.path,
            phase=sup.phase,
            stop_reason=sup.stop_reason,
            transitions=trs,
            reached=sup.reached_at is not None,
            time_to_reach=reach,
            held=sup.held,
            hold_max_deviation=float(max(self.hold_devs)) if sup.held and self.hold_devs else None,
            deviation_at_land=self.deviation_at_land,
            landed=landed,
            link_lost=lost,
            cycles=self.k,
            duration=0.0 if self.t_takeoff is None else t_end - self.t_takeoff,
            solves=len(self.solve_times),
            failures=self.failures,
            overruns=self.overruns,
            solve_ms=stats,
            sources=dict(self.sources),
            thrust_correction=self.adaptation.correction,
            thrust_map=self.thrust_map.describe(),
            final_position=None if last is None else tuple(float(v) for v in last.x[STATE.p]),
        )
        try:
            self.writer.write({"type": "summary", **res.summary()}, sync=True)
        except CrazyMpcError:
            pass
        return res

    def shutdown(self) -> None:
        self.runner.close()

    def on_sigint(self, _signum: int, _frame: object) -> None:
        """The Ctrl-C handler during a flight: counted, acted on by the supervisor next period."""
        self.interrupts += 1
        logger.warning("Ctrl-C (%d): %s", self.interrupts, "landing" if self.interrupts == 1 else "motors off")


def _status(step: Any) -> str:
    return str(getattr(getattr(step, "solution", None), "status", "unknown"))


def _succeeded(step: Any) -> bool:
    if step is None:
        return False
    source = getattr(step, "source", None)
    sol = getattr(step, "solution", None)
    return str(source) == "solution" and sol is not None and bool(getattr(sol, "success", False))
