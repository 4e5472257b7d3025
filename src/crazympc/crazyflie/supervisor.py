"""The flight supervisor: a pure state machine over phases, safety checks and input fallbacks.

Phases: ``IDLE -> TAKEOFF -> TRACK <-> HOLD -> LAND -> STOPPED``. Every call takes what the flight
loop observed and returns what changed; nothing here touches a radio, a clock or a file, so each rule
is unit-testable. Every phase change is a :class:`Transition` with a reason; input fallbacks are
:class:`Event` s with a reason.

Safety rules (checked every period, in this order):

==========================================  =====================================================
condition                                   action
==========================================  =====================================================
the link reports it is lost                 STOPPED (nothing can be sent any more)
second Ctrl-C                               STOPPED, motors off
first Ctrl-C                                LAND (safe: level, simple height controller)
no state for ``stale_after`` s, or NaN      LAND (blind: open-loop descent, then motors off)
position outside the geofence               LAND (safe)
battery below ``battery_min`` for a while   LAND (NMPC)
phase timeout (take-off, task, landing)     LAND (NMPC) / STOPPED for a landing
==========================================  =====================================================

Input fallback while the NMPC flies (:meth:`Supervisor.choose_input`): a fresh solution in time is
used; after a failed solve or one that missed its deadline, the last good plan sampled at the current
time (while it is at most ``max_plan_age`` old); then the hover controller for up to
``max_hover_time``; then LAND (safe).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from crazympc.errors import ConfigError
from crazympc.flight_options import SupervisorConfig

__all__ = [
    "Event",
    "Geofence",
    "InputMode",
    "LandMode",
    "Observation",
    "Phase",
    "Supervisor",
    "SupervisorConfig",
    "Transition",
]


class Phase(StrEnum):
    """Flight phases."""

    IDLE = "idle"
    TAKEOFF = "takeoff"
    TRACK = "track"
    HOLD = "hold"
    LAND = "land"
    STOPPED = "stopped"


class LandMode(StrEnum):
    """How a landing is flown."""

    #: The NMPC descends along a ramped reference (normal end, low battery, timeouts).
    NMPC = "nmpc"
    #: The simple hover controller descends in place, level (geofence, solver trouble, Ctrl-C).
    SAFE = "safe"
    #: No usable state: level, thrust ramped down below hover, then motors off.
    BLIND = "blind"


class InputMode(StrEnum):
    """Where a period's setpoint comes from (logged as the input source)."""

    SOLUTION = "solution"
    PREVIOUS_PLAN = "previous_plan"
    HOVER = "hover"
    SAFE_LAND = "safe_land"
    BLIND_LAND = "blind_land"
    MOTORS_OFF = "motors_off"


_ALLOWED: dict[Phase, frozenset[Phase]] = {
    Phase.IDLE: frozenset({Phase.TAKEOFF, Phase.STOPPED}),
    Phase.TAKEOFF: frozenset({Phase.TRACK, Phase.LAND, Phase.STOPPED}),
    Phase.TRACK: frozenset({Phase.HOLD, Phase.LAND, Phase.STOPPED}),
    Phase.HOLD: frozenset({Phase.TRACK, Phase.LAND, Phase.STOPPED}),
    Phase.LAND: frozenset({Phase.LAND, Phase.STOPPED}),
    Phase.STOPPED: frozenset(),
}


@dataclass(frozen=True)
class Geofence:
    """The box the vehicle must stay in, m (world frame).

    Attributes:
        lo, hi: Lower and upper corner (x, y, z), m.
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lo, dtype=float), np.asarray(self.hi, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ConfigError(f"geofence must be two triples of finite numbers, got {self.lo}, {self.hi}")
        if not np.all(lo < hi):
            raise ConfigError(f"geofence lower corner {self.lo} must be below its upper corner {self.hi}")
        object.__setattr__(self, "lo", tuple(float(v) for v in lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in hi))

    @classmethod
    def from_box(cls, position_min: np.ndarray, position_max: np.ndarray, margin: float) -> Geofence:
        """The box ``[position_min, position_max]`` (m) enlarged by ``margin`` m on every side."""
        lo = tuple(float(v) - margin for v in position_min)
        hi = tuple(float(v) + margin for v in position_max)
        return cls(lo, hi)  # type: ignore[arg-type]

    def contains(self, p: np.ndarray) -> bool:
        """``p`` (3,) m is inside the box (its faces included)."""
        return not (np.any(p < np.asarray(self.lo)) or np.any(p > np.asarray(self.hi)))

    def describe(self) -> str:
        return f"[{list(self.lo)}, {list(self.hi)}]"


@dataclass(frozen=True)
class Observation:
    """What the flight loop knows at the start of a period.

    Attributes:
        t: Time, s (the loop's clock).
        state: The latest measured state (13,), or ``None`` if none arrived yet.
        state_age: Age of that state, s (``None`` without a state).
        battery: Latest battery voltage, V (``None`` if unknown).
        link_lost: Why the link is lost, or ``None`` while it is up.
        interrupts: How many Ctrl-C (KeyboardInterrupt) arrived so far.
        deviation: Distance from the phase's target (take-off point or task target), m.
    """

    t: float
    state: np.ndarray | None
    state_age: float | None
    battery: float | None = None
    link_lost: str | None = None
    interrupts: int = 0
    deviation: float = math.inf


@dataclass(frozen=True)
class Transition:
    """A phase change with its reason."""

    t: float
    source: Phase
    target: Phase
    reason: str
    land_mode: LandMode | None = None

    def to_dict(self) -> dict[str, object]:
        return {
            "t": self.t,
            "from": self.source.value,
            "to": self.target.value,
            "reason": self.reason,
            "land_mode": None if self.land_mode is None else self.land_mode.value,
        }


@dataclass(frozen=True)
class Event:
    """A change of input source (a fallback or a recovery) with its reason."""

    t: float
    mode: InputMode
    reason: str

    def to_dict(self) -> dict[str, object]:
        return {"t": self.t, "mode": self.mode.value, "reason": self.reason}


@dataclass
class Supervisor:
    """The state machine. Create it, call :meth:`start`, then each period :meth:`check`, and while the
    NMPC flies :meth:`choose_input`.

    Attributes:
        config: Thresholds.
        geofence: The box the vehicle must stay in.
        tol: Position deviation from the task target counted as reached, m.
        phase: Current phase; ``land_mode``: how the current landing is flown.
        transitions: Every phase change so far; ``events``: every input-source change.
        reached_at: Time the task target was first within ``tol`` (``None`` if never).
        held: A full hold was completed.
        landed: A landing ended with the motors cut near the ground (or after a full blind descent).
    """

    config: SupervisorConfig
    geofence: Geofence
    tol: float
    phase: Phase = Phase.IDLE
    land_mode: LandMode | None = None
    transitions: list[Transition] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    reached_at: float | None = None
    held: bool = False
    landed: bool = False
    phase_since: float = 0.0
    _input_mode: InputMode = InputMode.SOLUTION
    _fault_since: float | None = None
    _battery_low_since: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.config, SupervisorConfig) or not isinstance(self.geofence, Geofence):
            raise ConfigError("supervisor needs a SupervisorConfig and a Geofence")
        tol = self.tol
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not math.isfinite(tol) or tol <= 0:
            raise ConfigError(f"supervisor tol = {tol!r} m must be a positive finite number")

    # ---- phase changes ---------------------------------------------------------------------------

    def _go(self, t: float, target: Phase, reason: str, land_mode: LandMode | None = None) -> Transition:
        if target not in _ALLOWED[self.phase]:
            raise ConfigError(f"supervisor: no transition {self.phase.value} -> {target.value} ({reason})")
        tr = Transition(t, self.phase, target, reason, land_mode if target is Phase.LAND else None)
        self.transitions.append(tr)
        self.phase = target
        self.phase_since = t
        if target is Phase.LAND:
            self.land_mode = land_mode
        elif target is not Phase.STOPPED:
            self.land_mode = None
        if target is Phase.STOPPED or (target is Phase.LAND and land_mode is not LandMode.NMPC):
            self._fault_since = None  # the NMPC no longer flies: its fallback chain ends
        return tr

    def start(self, t: float, reason: str = "take-off") -> Transition:
        """IDLE -> TAKEOFF."""
        return self._go(t, Phase.TAKEOFF, reason)

    def stop(self, t: float, reason: str) -> Transition | None:
        """-> STOPPED (from anywhere but STOPPED)."""
        if self.phase is Phase.STOPPED:
            return None
        return self._go(t, Phase.STOPPED, reason)

    def land(self, t: float, mode: LandMode, reason: str) -> Transition | None:
        """-> LAND in ``mode``; an ongoing landing only escalates (NMPC -> SAFE -> BLIND)."""
        if self.phase is Phase.STOPPED:
            return None
        if self.phase is Phase.IDLE:
            return self._go(t, Phase.STOPPED, f"{reason} (before take-off)")
        if self.phase is Phase.LAND:
            order = [LandMode.NMPC, LandMode.SAFE, LandMode.BLIND]
            assert self.land_mode is not None
            if order.index(mode) <= order.index(self.land_mode):
                return None
            since = self.phase_since
            tr = self._go(t, Phase.LAND, reason, mode)
            self.phase_since = since  # the landing timeout counts from the first LAND
            return tr
        return self._go(t, Phase.LAND, reason, mode)

    # ---- every period ----------------------------------------------------------------------------

    def check(self, obs: Observation) -> list[Transition]:
        """Apply the safety rules and the phase progress for one observation; returns the transitions."""
        out: list[Transition] = []

        def add(tr: Transition | None) -> None:
            if tr is not None:
                out.append(tr)

        c, t = self.config, obs.t
        if self.phase is Phase.STOPPED:
            return out
        if obs.link_lost is not None:
            add(self.stop(t, f"link lost: {obs.link_lost}"))
            return out
        if obs.interrupts >= 2:
            add(self.stop(t, "second Ctrl-C: motors off"))
            return out
        if obs.interrupts == 1:
            add(self.land(t, LandMode.SAFE, "Ctrl-C: landing in place (Ctrl-C again stops the motors)"))
        state = obs.state
        if state is None or obs.state_age is None:
            if self.phase is not Phase.IDLE:
                add(self.land(t, LandMode.BLIND, "no state received"))
        elif obs.state_age > c.stale_after:
            add(
                self.land(
                    t,
                    LandMode.BLIND,
                    f"state is stale: no log data for {1e3 * obs.state_age:.0f} ms "
                    f"(limit {1e3 * c.stale_after:.0f} ms)",
                )
            )
        elif not np.all(np.isfinite(state)):
            add(self.land(t, LandMode.BLIND, "state is not finite (NaN in the log data)"))
        else:
            p = np.asarray(state[:3], dtype=float)
            if not self.geofence.contains(p):
                reason = f"geofence: position {np.round(p, 3).tolist()} m outside {self.geofence.describe()}"
                add(self.land(t, LandMode.SAFE, reason))
        if obs.battery is not None and math.isfinite(obs.battery) and obs.battery < c.battery_min:
            if self._battery_low_since is None:
                self._battery_low_since = t
            if t - self._battery_low_since >= c.battery_debounce and self.phase in (
                Phase.TAKEOFF,
                Phase.TRACK,
                Phase.HOLD,
            ):
                add(self.land(t, LandMode.NMPC, f"battery {obs.battery:.2f} V below {c.battery_min:.2f} V"))
        else:
            self._battery_low_since = None
        out.extend(self._progress(obs))
        return out

    def _progress(self, obs: Observation) -> list[Transition]:
        c, t, out = self.config, obs.t, []
        elapsed = t - self.phase_since
        dev = obs.deviation
        if self.phase is Phase.TAKEOFF:
            if dev <= c.takeoff_tol:
                out.append(self._go(t, Phase.TRACK, f"take-off point reached within {c.takeoff_tol:g} m"))
            elif elapsed > c.takeoff_timeout:
                out.append(
                    self._go(
                        t,
                        Phase.LAND,
                        f"take-off timed out after {c.takeoff_timeout:g} s ({dev:.3f} m from the take-off point)",
                        LandMode.NMPC,
                    )
                )
        elif self.phase is Phase.TRACK:
            if dev <= self.tol:
                if self.reached_at is None:
                    self.reached_at = t
                out.append(self._go(t, Phase.HOLD, f"target reached within {self.tol:g} m ({dev:.3f} m)"))
            elif self._task_elapsed(t) > c.task_timeout:
                out.append(
                    self._go(
                        t,
                        Phase.LAND,
                        f"task timed out after {c.task_timeout:g} s ({dev:.3f} m from the target)",
                        LandMode.NMPC,
                    )
                )
        elif self.phase is Phase.HOLD:
            if dev > self.tol:
                out.append(self._go(t, Phase.TRACK, f"left the {self.tol:g} m tolerance while holding ({dev:.3f} m)"))
            elif elapsed >= c.hold_time:
                self.held = True
                out.append(self._go(t, Phase.LAND, f"held within {self.tol:g} m for {c.hold_time:g} s", LandMode.NMPC))
            elif self._task_elapsed(t) > c.task_timeout:
                out.append(
                    self._go(t, Phase.LAND, f"task timed out after {c.task_timeout:g} s while holding", LandMode.NMPC)
                )
        elif self.phase is Phase.LAND:
            state = obs.state
            if self.land_mode is LandMode.BLIND:
                if elapsed >= c.blind_land_time:
                    self.landed = True
                    out.append(self._go(t, Phase.STOPPED, f"blind descent of {c.blind_land_time:g} s done: motors off"))
            elif state is not None and np.all(np.isfinite(state)) and state[2] < c.land_cut_height:
                self.landed = True
                out.append(self._go(t, Phase.STOPPED, f"landed (z = {state[2]:.3f} m): motors off"))
            elif elapsed > c.land_timeout:
                out.append(self._go(t, Phase.STOPPED, f"landing timed out after {c.land_timeout:g} s: motors off"))
        return out

    def _task_elapsed(self, t: float) -> float:
        started = next(
            (tr.t for tr in reversed(self.transitions) if tr.target is Phase.TRACK and tr.source is Phase.TAKEOFF),
            self.phase_since,
        )
        return t - started

    def choose_input(self, t: float, fresh: bool, reason: str, plan_age: float | None) -> InputMode:
        """The input source for a period in which the NMPC was asked for a solution.

        Args:
            t: Time, s.
            fresh: A successful solution arrived within the period.
            reason: Why not (solver status or "missed the deadline"), for the log.
            plan_age: Age of the last good plan at ``t`` (``None`` without one), s. A solve that
                missed its deadline but succeeded later refreshes the plan: a solver that is slower
                than the period flies on its late plans; one that stops producing plans lands.

        Returns:
            :attr:`InputMode.SOLUTION`, ``PREVIOUS_PLAN``, ``HOVER``, or ``SAFE_LAND`` after a LAND
            transition (appended to :attr:`transitions`).
        """
        c = self.config
        if fresh:
            self._fault_since = None
            mode = InputMode.SOLUTION
            if self._input_mode is not mode:
                self.events.append(Event(t, mode, "fresh solution again"))
            self._input_mode = mode
            return mode
        if self._fault_since is None:
            self._fault_since = t
        age = plan_age if plan_age is not None else t - self._fault_since
        if plan_age is not None and plan_age <= c.max_plan_age:
            mode = InputMode.PREVIOUS_PLAN
        elif age <= c.max_plan_age + c.max_hover_time:
            mode = InputMode.HOVER
        else:
            self.land(t, LandMode.SAFE, f"no usable NMPC plan for {age:.2f} s ({reason})")
            mode = InputMode.SAFE_LAND
        if mode is not self._input_mode:
            self.events.append(Event(t, mode, reason))
        self._input_mode = mode
        return mode

    @property
    def stop_reason(self) -> str | None:
        """The reason of the transition to STOPPED (``None`` before)."""
        return next((tr.reason for tr in reversed(self.transitions) if tr.target is Phase.STOPPED), None)
