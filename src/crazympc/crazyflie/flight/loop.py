"""The flight loop: one period after another from the first state to motors off (see the package's
docstring for what one period does)."""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from datetime import UTC, datetime
from typing import Any

import numpy as np

from crazympc.config import RunConfig
from crazympc.controller import Controller
from crazympc.crazyflie.adaptation import ThrustAdaptation
from crazympc.crazyflie.calibration import VehicleProfile
from crazympc.crazyflie.flight.course import Course
from crazympc.crazyflie.flight.inputs import SetpointSource
from crazympc.crazyflie.flight.planning import Planner
from crazympc.crazyflie.flight.result import FlightResult, FlightStats, PathWindow
from crazympc.crazyflie.flight.worker import SolveOutcome
from crazympc.crazyflie.flightlog import FlightLogWriter
from crazympc.crazyflie.link import Clock, Link, StateSample, rotation, send_zero_setpoints
from crazympc.crazyflie.supervisor import Geofence, InputMode, LandMode, Observation, Phase, Supervisor, Transition
from crazympc.dynamics import STATE, Dynamics, hover_state
from crazympc.errors import ConfigError, CrazyMpcError, LinkError
from crazympc.flight_options import FlightOptions
from crazympc.records import provenance
from crazympc.setpoint import RpytSetpoint, ThrustMap
from crazympc.sim.closed_loop import control_period

logger = logging.getLogger(__name__)

#: What a period observed: the latest sample, its state if finite, its age, the battery, the deviation.
_Seen = tuple[StateSample | None, np.ndarray | None, float | None, float | None, float]


class FlightLoop:
    """One flight from the first state to motors off, on the link's clock.

    Args:
        cfg: The run configuration (task target, tolerance and start height; the log's header).
        opts: The flight's options.
        dynamics: The controller's model.
        bounds: The OCP's state bounds (x_min, x_max), (13,) each: the geofence (their position part
            enlarged by ``supervisor.geofence_margin``), the start checks and the projection box.
        controller: What is flown (``controller.nlp.N`` gives the reference's node count).
        thrust_map, link, writer, profile: Force -> command; the vehicle; the log; its calibration.
        path: A path task's window (``None``: a set-point task); its reference is ``cfg.task.reference()``.
    """

    def __init__(
        self,
        cfg: RunConfig,
        opts: FlightOptions,
        dynamics: Dynamics,
        bounds: tuple[np.ndarray, np.ndarray],
        controller: Controller,
        thrust_map: ThrustMap,
        link: Link,
        writer: FlightLogWriter,
        profile: VehicleProfile | None,
        path: PathWindow | None = None,
    ):
        self.cfg, self.opts, self.dynamics = cfg, opts, dynamics
        self.path = path
        self.pos_min, self.pos_max = (np.asarray(b, float)[STATE.p] for b in bounds)
        self.controller, self.thrust_map, self.link, self.writer = controller, thrust_map, link, writer
        self.profile = profile
        self.clock: Clock = link.clock
        self.h = control_period(controller)
        self.N = int(getattr(controller.nlp, "N", 20))  # type: ignore[attr-defined]
        self.period = opts.period
        fence = Geofence.from_box(self.pos_min, self.pos_max, opts.supervisor.geofence_margin)
        path_time = None if path is None else path.path_time
        self.supervisor = Supervisor(opts.supervisor, fence, cfg.task.tol, path_time=path_time)
        self.adaptation = ThrustAdaptation(dynamics.params.mass, dynamics.params.gravity, opts.adaptation)
        reference = None if path is None else cfg.task.reference()
        self.course = Course(
            cfg.task.target, self.h, self.N, opts.land_speed, opts.reference_speed, reference, path_time
        )
        self.inputs = SetpointSource(dynamics, thrust_map, opts, self.course, self.clock)
        self.stats = FlightStats()
        self.planner = Planner(controller, link, dynamics, opts, bounds, self.h, self.stats)
        self.warmup_step: Any = None
        self.interrupts = 0
        self.t_start = 0.0
        self.t_takeoff: float | None = None
        self.last_valid: np.ndarray | None = None
        #: This period's (path time of the sample, reference position) in the PATH phase, else ``None``.
        self.path_seen: tuple[float, np.ndarray] | None = None

    # ---- the whole flight ------------------------------------------------------------------------

    def run(self) -> FlightResult:
        """Wait for the first state, warm up, take off, fly every period until STOPPED, motors off."""
        clock, sup = self.clock, self.supervisor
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
                "takeoff_point": self.course.takeoff_point,
                "target": self.course.target,
                "latency_est": self.planner.latency,
                **self._path_points(),
            },
            sync=True,
        )
        self.link.send_setpoint(RpytSetpoint.zero())  # unlocks the thrust (docs/crazyflie.md)
        t = clock.now()
        sup.start(t, f"take-off to {np.round(self.course.takeoff_point, 3).tolist()} m")
        self.t_takeoff = t
        if self.warmup_step is not None:
            self.planner.accept(self.warmup_step, t)  # anchored at the take-off: the vehicle is still where it was
        self.adaptation.reset()
        self.inputs.hover.reset()
        self._periods(t)
        self._motors_off()
        return self._finish()

    def _periods(self, t: float) -> None:
        """Every period from the take-off at ``t`` until STOPPED (or ``max_duration``)."""
        opts, clock, sup = self.opts, self.clock, self.supervisor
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
        """Check the start against the geofence and the box, set the take-off point, warm the solver up."""
        x0 = first.x
        p0 = x0[STATE.p]
        fence = self.supervisor.geofence
        if not fence.contains(p0):
            raise ConfigError(
                f"the vehicle is at {np.round(p0, 3).tolist()} m, outside the geofence "
                f"{fence.describe()}: not taking off"
            )
        height = self.opts.takeoff_height
        if height is None:
            start_z = float(self.cfg.task.start[2])
            height = start_z if start_z >= 0.1 else 0.3
        course = self.course
        course.takeoff_point = np.array([p0[0], p0[1], max(p0[2], 0.0) + height])
        points = [("take-off point", course.takeoff_point), ("target", course.target)]
        if course.end_point is not None:
            points = [points[0], ("path's start", course.target), ("path's end", course.end_point)]
        for name, point in points:
            if np.any(point[:3] < self.pos_min) or np.any(point[:3] > self.pos_max):
                raise ConfigError(
                    f"the {name} {np.round(point, 3).tolist()} m is outside the OCP box "
                    f"[{self.pos_min.tolist()}, {self.pos_max.tolist()}] m"
                )
        times = []
        x_ref = hover_state(course.takeoff_point)
        for _ in range(self.opts.warmup_solves):  # warm starts; the last plan is the first one flown
            t0 = time.perf_counter()
            self.warmup_step = self.controller.step(x0, x_ref)
            times.append(time.perf_counter() - t0)
        self.planner.restart_estimate()
        synchronous = self.planner.runner.synchronous
        if times and not synchronous:
            self.planner.latency = float(min(np.median(times), 5.0 * self.period))
        elif synchronous:
            self.planner.latency = 0.0

    # ---- one period --------------------------------------------------------------------------------

    def _observe(self, t: float) -> tuple[_Seen, list[Transition]]:
        """Read the link, let the supervisor check it; what was seen and the transitions it made."""
        sup, link = self.supervisor, self.link
        sample = link.latest_state()
        battery = link.latest_battery()
        x_meas = None if sample is None else sample.x
        age = None if sample is None else max(t - sample.t, 0.0)
        valid = x_meas is not None and bool(np.isfinite(x_meas).all())
        if valid:
            self.last_valid = x_meas[STATE.p].copy()
        self.path_seen = None
        dev = self._deviation(sample) if valid else math.inf
        volts = None if battery is None else battery.voltage
        n_before = len(sup.transitions)
        sup.check(Observation(t, x_meas, age, volts, link.lost, self.interrupts, dev))
        return (sample, x_meas if valid else None, age, volts, dev), sup.transitions[n_before:]

    def _deviation(self, sample: StateSample) -> float:
        """Distance from the phase's target; in the PATH phase from the path's reference at the sample's
        time (``sample.t - link_latency``), counted in the tracking error inside the window."""
        course, p = self.course, sample.x[STATE.p]
        t_sample = sample.t - self.opts.link_latency
        p_ref = course.path_reference(t_sample) if self.supervisor.phase is Phase.PATH else None
        if p_ref is None or course.path_start is None or self.path is None:
            return float(np.linalg.norm(p - course.phase_target(self.supervisor.phase)))
        dev = float(np.linalg.norm(p - p_ref))
        path_t = t_sample - course.path_start
        self.path_seen = (path_t, p_ref)
        if self.path.counts(path_t):
            self.stats.tracking_errors.append(dev)
        return dev

    def _cycle(self, t: float, transitions: list[Transition]) -> None:
        """One period at ``t``: observe, solve, choose the input, send it, log it."""
        sup = self.supervisor
        seen, new = self._observe(t)
        sample, x, age, volts, dev = seen
        transitions = transitions + new
        self._after_transitions(t, transitions, x)
        if sup.phase is Phase.PATH and self.path_seen is None and sample is not None and x is not None:
            dev = self._deviation(sample)  # the path began this period: measured against it from now on
        record: dict[str, Any] = {
            "type": "cycle",
            "k": self.stats.cycles,
            "t": t - self.t_start,
            "x_meas": None if sample is None else sample.x,
            "state_age": age,
            "battery": volts,
            "deviation": dev,
        }
        if sup.phase is Phase.STOPPED:
            self._send_zero(record)
            self._log(record, transitions, InputMode.MOTORS_OFF)
            return
        if x is not None and sup.phase is Phase.HOLD:
            self.stats.hold_devs.append(dev)
        elif sup.phase in (Phase.TRACK, Phase.PATH):
            self.stats.hold_devs = []
        ph = sup.phase
        mode, outcome, more = self._input_mode(t, sample if x is not None else None)
        transitions = transitions + more
        self.inputs.note_mode(mode, x)
        planner = self.planner
        sp, u_model, force, extra = self.inputs.command(mode, t, x, planner.plan, self.adaptation.correction)
        self.link.send_setpoint(sp)
        planner.predictor.record(self.clock.now(), u_model)
        commanded = self.thrust_map.force(sp.thrust)
        if x is not None and sample is not None and ph is not Phase.LAND:
            R = rotation(x[STATE.q])
            self.adaptation.update(sample.t, float(x[2]), float(sample.v_world[2]), float(R[2, 2]), commanded)
        record.update(extra)
        record.update(
            {
                "setpoint": sp.to_dict(),
                "force_planned": force,
                "force_commanded": commanded,
                "thrust_correction": self.adaptation.correction,
                "thrust_estimate": self.adaptation.estimate,
                "latency_est": planner.latency,
                "target": self._target(),
            }
        )
        record.update(self._estimates())
        if self.path_seen is not None:
            record["path_t"], record["p_ref"] = self.path_seen
        if outcome is not None:
            record.update(outcome.log_fields())
        self._log(record, transitions, mode)

    def _input_mode(
        self, t: float, sample: StateSample | None
    ) -> tuple[InputMode, SolveOutcome | None, list[Transition]]:
        """The period's input source (solving first where the NMPC flies; ``sample``: a valid one)."""
        sup = self.supervisor
        ph, land_mode = sup.phase, sup.land_mode
        flying = (Phase.TAKEOFF, Phase.TRACK, Phase.PATH, Phase.HOLD)
        if ph in flying or (ph is Phase.LAND and land_mode is LandMode.NMPC):
            if sample is None:
                # unreachable: an invalid state makes the supervisor land blind
                return InputMode.BLIND_LAND, None, []
            planner = self.planner
            outcome = planner.solve(t, sample, self.course.reference(ph, t + planner.latency), ph)
            plan_age = None if planner.plan is None else self.clock.now() - planner.plan.t0
            n_before = len(sup.transitions)
            mode = sup.choose_input(self.clock.now(), outcome.fresh, outcome.reason, plan_age)
            new = sup.transitions[n_before:]
            if new:
                self._after_transitions(t, new, sample.x)
            return mode, outcome, new
        if ph is Phase.LAND and land_mode is LandMode.SAFE:
            return InputMode.SAFE_LAND, None, []
        return InputMode.BLIND_LAND, None, []

    def _after_transitions(self, t: float, transitions: list[Transition], x: np.ndarray | None) -> None:
        course = self.course
        for tr in transitions:
            logger.info("%.2f s: %s -> %s: %s", t - self.t_start, tr.source.value, tr.target.value, tr.reason)
            seen = self.last_valid if self.last_valid is not None else course.takeoff_point
            if course.on_transition(tr, t, x[STATE.p] if x is not None else seen):
                self.inputs.hover.reset()
            if tr.target is Phase.LAND and tr.source is Phase.HOLD and x is not None:
                self.stats.deviation_at_land = float(np.linalg.norm(x[STATE.p] - course.target))

    # ---- sending, logging and the result -------------------------------------------------------------

    def _target(self) -> np.ndarray:
        """The logged target: the path's reference at the sample's time in the PATH phase, else the phase's."""
        if self.path_seen is not None and self.supervisor.phase is Phase.PATH:
            return self.path_seen[1]
        return self.course.phase_target(self.supervisor.phase)

    def _send_zero(self, record: dict[str, Any]) -> None:
        self.link.send_setpoint(RpytSetpoint.zero())
        record.update(
            {
                "setpoint": RpytSetpoint.zero().to_dict(),
                "force_planned": 0.0,
                "force_commanded": 0.0,
                "thrust_correction": self.adaptation.correction,
                "target": self._target(),
            }
        )

    def _motors_off(self) -> None:
        if self.link.lost is not None:
            return
        send_zero_setpoints(self.link, self.opts.final_zero_time)

    def _log(self, record: dict[str, Any], transitions: list[Transition], mode: InputMode) -> None:
        sup, stats = self.supervisor, self.stats
        stats.sources[mode.value] = stats.sources.get(mode.value, 0) + 1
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
        stats.cycles += 1

    def _write_event_cycle(self, t: float, transitions: list[Transition]) -> None:
        record: dict[str, Any] = {"type": "cycle", "k": self.stats.cycles, "t": t - self.t_start, "x_meas": None}
        self._send_zero(record)
        self._log(record, transitions, InputMode.MOTORS_OFF)

    def write_header(self) -> None:
        """The log's first record: what flies, with which options, map, profile, target and geofence."""
        cfg, fence = self.cfg, self.supervisor.geofence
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
                "adaptation": self._adaptation_header(),
                "target": self.course.target,
                "tol": cfg.task.tol,
                "path": None if self.path is None else {**dataclasses.asdict(self.path), **self._path_points()},
                "geofence_min": fence.lo,
                "geofence_max": fence.hi,
                "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                "provenance": provenance(),
            },
            sync=True,
        )

    def _estimates(self) -> dict[str, Any]:
        """The estimator's state this period, logged with the thrust correction: the disturbance
        acceleration (world frame, m/s^2) and the motor states (model units) it holds, when it runs."""
        est = self.planner.estimator
        if est is None:
            return {}
        out: dict[str, Any] = {"disturbance": est.disturbance.copy()}
        if est.dynamics.motor_tau:
            out["motors_est"] = np.asarray(est.motors, dtype=float).copy()
        return out

    def _adaptation_header(self) -> dict[str, Any]:
        """What adapts in flight and what is held fixed (the header's ``adaptation``): the online thrust
        correction, the offset-free disturbance estimate and the motor lag the predictions use (fixed:
        there is no online lag estimate)."""
        est = self.planner.estimator
        pr = None if est is None else est.options
        return {
            "thrust_correction": self.opts.adaptation.enabled,
            "offset_free": bool(pr is not None and pr.offset_free),
            "observer_gain": None if pr is None else pr.observer_gain,
            "motor_time_constant": self.planner.predictor.tau,
            "model_mass": self.dynamics.params.mass,
            "gravity": self.dynamics.params.gravity,
        }

    def _path_points(self) -> dict[str, Any]:
        course = self.course
        if course.start_point is None:
            return {}
        return {"path_start_point": course.start_point, "path_end_point": course.end_point}

    def _finish(self) -> FlightResult:
        last = self.link.latest_state()
        res = self.stats.result(
            self.supervisor,
            (self.link.uri, self.cfg.method.value, self.cfg.task_name, self.writer.path),
            self.t_takeoff,
            self.clock.now(),
            (self.adaptation.correction, self.thrust_map.describe()),
            None if last is None else last.x[STATE.p],
            self.path,
        )
        try:
            self.writer.write({"type": "summary", **res.summary()}, sync=True)
        except CrazyMpcError:
            pass
        return res

    def shutdown(self) -> None:
        self.planner.close()

    def on_sigint(self, _signum: int, _frame: object) -> None:
        """The Ctrl-C handler during a flight: counted, acted on by the supervisor next period."""
        self.interrupts += 1
        logger.warning("Ctrl-C (%d): %s", self.interrupts, "landing" if self.interrupts == 1 else "motors off")
